"""A copy of a keypoint-stage model with its ``fishnb_topdown`` metadata changed, the network untouched."""

import json
import sys
from collections.abc import Callable
from pathlib import Path

from fishnb.detect.topdown import METADATA_TOPDOWN, load_keypoint_model
from fishnb.errors import FishnbInputError
from fishnb.output import atomic_path


def describe_dataset(dataset) -> str:
    """A dataset as a model's record names it: the folder and, for a synthetic one, the ``fishnb synth`` options."""
    folder = Path(dataset)
    folder = folder.parent if folder.suffix in (".yaml", ".yml") else folder
    meta = folder / "meta.json"
    if not meta.is_file():
        return folder.name
    options = json.loads(meta.read_text()).get("options", {})
    return f"{folder.name} (fishnb synth --scene {options.get('scene')} --seed {options.get('seed')} --pairs {options.get('pairs')})"


def check_paths(model: Path, out: Path, reads=()) -> None:
    """Refuse a missing model, an output folder that does not exist, and an output that is the model or another of ``reads`` (no output
    overwrites an input)."""
    if not model.is_file():
        raise FishnbInputError(f"{model}: no such keypoint model file")
    for path in (model, *reads):
        if out.resolve() == Path(path).resolve():
            raise FishnbInputError(f"{out}: is {path}, which this command reads; write the new model to another file")
    if not out.parent.is_dir():
        raise FishnbInputError(f"{out.parent}: no such folder for the new model (make it first)")


def rewrite_keypoint_metadata(model: Path, out: Path, update: Callable[[dict], None]) -> None:
    """Write ``out``: the keypoint model ``model`` with ``update`` applied to its metadata settings (in place), read back as fishnb reads it."""
    import onnx

    model, out = Path(model), Path(out)
    check_paths(model, out)
    try:
        proto = onnx.load(str(model))
    except Exception as err:  # onnx raises its own decode errors
        raise FishnbInputError(f"{model}: not an ONNX model ({err})") from None
    entry = next((e for e in proto.metadata_props if e.key == METADATA_TOPDOWN), None)
    if entry is None:
        raise FishnbInputError(f"{model}: has no '{METADATA_TOPDOWN}' metadata: not a keypoint-stage model")
    settings = json.loads(entry.value)
    update(settings)
    entry.value = json.dumps(settings)
    with atomic_path(out) as temp:
        onnx.save(proto, str(temp))
    load_keypoint_model(out)  # what fishnb will read


def run_script(prog: str, action: Callable[[], str]) -> int:
    """A script's exit status: 0 after printing what ``action`` returns, 2 with ``PROG: error: ...`` on bad input."""
    try:
        line = action()
    except FishnbInputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    print(line)
    return 0
