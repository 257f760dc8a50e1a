"""StereoMorph's XML4R text: R lists, vectors and matrices as XML-like tags.

StereoMorph (Olsen & Westneat 2015) stores calibrations and shapes in this
layout, one element per tag::

    <calibration type=list>
        <nx type=vector names=FALSE length=1 as.numeric=TRUE >9</nx>
        <img.size type=matrix rownames=TRUE colnames=TRUE nrow=2 ncol=2 as.numeric=TRUE >
                w   h
            L   1920    1080
        </img.size>
    </calibration>

Values are tab-separated, ``NA`` is missing.  A list becomes a ``dict``, a
vector an :class:`RVector`, a matrix an :class:`RMatrix`; tags of any other
type (arrays) are kept as :class:`RRaw` lines so that a file written back
keeps them.  Parse errors name the file and line.
"""

import math
import re
from dataclasses import dataclass

import numpy as np

from fishnb.errors import FishnbInputError

_OPEN = re.compile(r"^<([A-Za-z0-9_.]+)((?:\s+[A-Za-z0-9_.]+=[^\s>]*)*)\s*>(.*)$")
_ATTRIBUTE = re.compile(r"([A-Za-z0-9_.]+)=([^\s>]*)")


@dataclass
class RVector:
    """An R vector: numbers (float, NaN for NA) or strings (None for NA), optionally named."""

    values: list
    names: list | None = None
    numeric: bool = True
    logical: bool = False


@dataclass
class RMatrix:
    """An R matrix: ``values`` is float (NaN for NA) when numeric, else an object array of strings."""

    values: np.ndarray
    rownames: list | None = None
    colnames: list | None = None

    @property
    def numeric(self) -> bool:
        return self.values.dtype.kind == "f"


@dataclass
class RRaw:
    """An element fishnb does not interpret: its opening tag and body lines, kept verbatim."""

    tag: str
    lines: list


def _true(attributes: dict, key: str) -> bool:
    return attributes.get(key, "FALSE").strip("'\"").upper() == "TRUE"


def _value(text: str, numeric: bool, where: str):
    if text == "NA":
        return math.nan if numeric else None
    if not numeric:
        return text
    try:
        return float(text)
    except ValueError:
        raise FishnbInputError(f"{where}: {text!r} is not a number") from None


class _Lines:
    """The file's lines with their numbers, tabs kept (they separate values)."""

    def __init__(self, text: str, path: str):
        self.path = path
        self.items = []
        for number, line in enumerate(text.splitlines(), 1):
            # One-line elements: "<a ...>value</a>" splits into tag, value and close.
            for piece in re.split(r"(?<=>)(?=[^\s<])|(?<=\S)(?=</)", line.strip()):
                self.items.append((number, piece.strip(" \t")))
        self.position = 0

    def where(self, number: int) -> str:
        return f"{self.path}, line {number}"

    def next(self):
        if self.position >= len(self.items):
            raise FishnbInputError(f"{self.path}: the file ends inside a tag (a closing </...> is missing)")
        item = self.items[self.position]
        self.position += 1
        return item


def _element(lines: _Lines, number: int, line: str):
    match = _OPEN.match(line)
    if match is None:
        raise FishnbInputError(f"{lines.where(number)}: expected an opening tag like <name type=...>, got {line[:60]!r}")
    name, attributes = match.group(1), dict(_ATTRIBUTE.findall(match.group(2)))
    kind = attributes.get("type", "vector").strip("'\"")
    body = []
    while True:
        item_number, item = lines.next()
        if item == f"</{name}>":
            break
        if kind == "list" and item.startswith("<") and not item.startswith("</"):
            body.append(_element(lines, item_number, item))
        elif item.startswith("</"):
            raise FishnbInputError(f"{lines.where(item_number)}: {item} closes a tag, but <{name}> (line {number}) is open")
        else:
            body.append((item_number, item))
    if kind == "list":
        return name, dict(body)
    content = [(n, text) for n, text in body if text != ""]
    if kind in ("vector", "logical"):
        return name, _vector(lines, content, attributes, kind)
    if kind == "matrix":
        return name, _matrix(lines, number, content, attributes)
    return name, RRaw(line, [text for _, text in body])


def _vector(lines: _Lines, content, attributes, kind) -> RVector:
    numeric = _true(attributes, "as.numeric") and kind != "logical"
    names = None
    if _true(attributes, "names") and content:
        names = content[0][1].split("\t")
        content = content[1:]
    values = [_value(text, numeric, lines.where(n)) for n, text in content]
    if names is not None and len(names) != len(values):
        raise FishnbInputError(f"{lines.where(content[0][0] if content else 0)}: {len(names)} names but {len(values)} values")
    return RVector(values, names, numeric, kind == "logical")


def _matrix(lines: _Lines, number: int, content, attributes) -> RMatrix:
    numeric = _true(attributes, "as.numeric")
    colnames = None
    if _true(attributes, "colnames") and content:
        colnames = content[0][1].split("\t")
        content = content[1:]
    rownames = [] if _true(attributes, "rownames") else None
    rows = []
    for n, text in content:
        cells = text.split("\t")
        if rownames is not None:
            rownames.append(cells.pop(0))
        rows.append([_value(cell, numeric, f"{lines.where(n)}, column {j + 1}") for j, cell in enumerate(cells)])
    widths = {len(row) for row in rows}
    if len(widths) > 1:
        raise FishnbInputError(f"{lines.where(number)}: the rows of this matrix have different numbers of values ({sorted(widths)})")
    for key, count in (("nrow", len(rows)), ("ncol", widths.pop() if widths else 0)):
        expected = attributes.get(key)
        if expected is not None and expected.isdigit() and int(expected) != count:
            raise FishnbInputError(f"{lines.where(number)}: the tag says {key}={expected} but the matrix has {count}")
    values = np.array(rows, dtype=float if numeric else object).reshape(len(rows), -1)
    return RMatrix(values, rownames, colnames)


def parse_xml4r(text: str, path: str = "<text>") -> tuple[str, dict]:
    """The root element of an XML4R text: ``(name, contents)``; contents is a dict for a list."""
    lines = _Lines(text, path)
    while lines.position < len(lines.items) and lines.items[lines.position][1] == "":
        lines.position += 1
    if lines.position == len(lines.items):
        raise FishnbInputError(f"{path}: the file is empty")
    number, line = lines.next()
    return _element(lines, number, line)


# ---------------------------------------------------------------- writing


def _format(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "NA"
    if isinstance(value, (float, np.floating)):
        return repr(float(value)) if not float(value).is_integer() else str(int(value))
    return str(value)


def _write(name: str, value, indent: int, out: list) -> None:
    pad = "\t" * indent
    if isinstance(value, dict):
        out.append(f"{pad}<{name} type=list>")
        for key, item in value.items():
            _write(key, item, indent + 1, out)
    elif isinstance(value, RVector):
        kind = "logical" if value.logical else "vector"
        named = value.names is not None
        head = f"{pad}<{name} type={kind} names={str(named).upper()} length={len(value.values)} as.numeric={str(value.numeric).upper()} >"
        if len(value.values) == 1 and not named:
            out.append(f"{head}{_format(value.values[0])}</{name}>")
            return
        out.append(head)
        if named:
            out += ["", pad + "\t" + "\t".join(value.names)]
        out += [f"{pad}\t{_format(v)}" for v in value.values]
    elif isinstance(value, RMatrix):
        rows, cols = value.values.shape
        out.append(
            f"{pad}<{name} type=matrix rownames={str(value.rownames is not None).upper()} "
            f"colnames={str(value.colnames is not None).upper()} nrow={rows} ncol={cols} as.numeric={str(value.numeric).upper()} >"
        )
        lead = pad + "\t" + ("\t" if value.rownames is not None else "")
        if value.colnames is not None:
            out.append(lead + "\t".join(value.colnames))
        for r in range(rows):
            cells = [_format(v) for v in value.values[r]]
            if value.rownames is not None:
                cells.insert(0, value.rownames[r])
            out.append(pad + "\t" + "\t".join(cells))
    elif isinstance(value, RRaw):
        out.append(pad + value.tag)
        out += [pad + "\t" + line for line in value.lines]
    else:
        raise TypeError(f"cannot write {type(value).__name__} as XML4R")
    out.append(f"{pad}</{name}>")


def dump_xml4r(name: str, contents: dict) -> str:
    """XML4R text of a root list (inverse of :func:`parse_xml4r`), in StereoMorph's layout."""
    out: list = []
    _write(name, contents, 0, out)
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- as JSON


def xml4r_to_json(value):
    """Plain JSON values of parsed XML4R (for a rig's ``extra``); :func:`xml4r_from_json` inverts it."""
    if isinstance(value, dict):
        return {"list": {key: xml4r_to_json(item) for key, item in value.items()}}
    if isinstance(value, RVector):
        return {"vector": [None if v != v else v for v in value.values] if value.numeric else value.values,
                "names": value.names, "numeric": value.numeric, "logical": value.logical}
    if isinstance(value, RMatrix):
        cells = np.where(np.isnan(value.values), None, value.values) if value.numeric else value.values
        return {"matrix": cells.tolist(), "numeric": value.numeric, "rownames": value.rownames, "colnames": value.colnames}
    return {"raw": [value.tag, value.lines]}


def xml4r_from_json(value):
    """Parsed XML4R values back from :func:`xml4r_to_json`."""
    if "list" in value:
        return {key: xml4r_from_json(item) for key, item in value["list"].items()}
    if "vector" in value:
        values = [np.nan if v is None else v for v in value["vector"]] if value["numeric"] else value["vector"]
        return RVector(values, value["names"], value["numeric"], value["logical"])
    if "matrix" in value:
        dtype = float if value["numeric"] else object
        cells = [[np.nan if v is None and value["numeric"] else v for v in row] for row in value["matrix"]]
        return RMatrix(np.array(cells, dtype=dtype).reshape(len(cells), -1), value["rownames"], value["colnames"])
    return RRaw(*value["raw"])
