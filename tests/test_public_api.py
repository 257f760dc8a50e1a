"""The public API: ``fishnb.__all__`` resolves, leaks nothing, and the notebooks import only public names."""

import ast
import importlib
import json
from pathlib import Path

import pytest

import fishnb

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))
MODULES = {"plotting", "widgets", "notebook"}  # fishnb's modules a notebook imports whole


def test_every_public_name_resolves_and_nothing_else_is_offered():
    assert fishnb.__all__ == sorted(fishnb.__all__) and len(fishnb.__all__) >= 12
    for name in fishnb.__all__:
        value = getattr(fishnb, name)
        assert getattr(value, "__name__", name) == name and not isinstance(value, type(fishnb))
    assert not {"jax", "_jax", "importlib"} & set(dir(fishnb))
    with pytest.raises(AttributeError, match="no attribute 'jax'"):
        fishnb.jax  # noqa: B018


@pytest.mark.parametrize("package", ["fishnb.stereo", "fishnb.detect", "fishnb.growth", "fishnb.formats", "fishnb.plotting"])
def test_stage_packages_export_what_they_list(package):
    module = importlib.import_module(package)
    assert module.__all__ and all(hasattr(module, name) for name in module.__all__)


def _imports(notebook: Path):
    source = "\n".join("".join(cell["source"]) for cell in json.loads(notebook.read_text())["cells"] if cell["cell_type"] == "code")
    tree = ast.parse("\n".join(line for line in source.splitlines() if not line.lstrip().startswith(("%", "!"))))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "fishnb":
            yield node.module, [alias.name for alias in node.names]
        elif isinstance(node, ast.Import):
            yield from ((alias.name, []) for alias in node.names if alias.name.split(".")[0] == "fishnb")


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebooks_import_only_public_names(notebook):
    """A name comes from ``fishnb`` or from a module's ``__all__``; a whole module only if it is one of :data:`MODULES`."""
    found = list(_imports(notebook))
    assert found
    for module_name, names in found:
        if module_name == "fishnb":
            assert set(names) <= set(fishnb.__all__) | MODULES, (notebook.name, names)
            continue
        module = importlib.import_module(module_name)
        public = getattr(module, "__all__", None)
        assert public is not None, f"{notebook.name}: {module_name} has no __all__"
        assert set(names) <= set(public), (notebook.name, module_name, sorted(set(names) - set(public)))


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebooks_call_figures_and_widgets_that_exist(notebook):
    """``plotting.plot_x`` and ``widgets.x`` in a notebook name public functions (figures were renamed ``plot_*``)."""
    from fishnb import plotting, widgets

    source = "\n".join("".join(cell["source"]) for cell in json.loads(notebook.read_text())["cells"] if cell["cell_type"] == "code")
    tree = ast.parse("\n".join(line for line in source.splitlines() if not line.lstrip().startswith(("%", "!"))))
    modules = {"plotting": plotting, "widgets": widgets}
    used = [(node.value.id, node.attr) for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules]
    for module, name in used:
        assert hasattr(modules[module], name), f"{notebook.name}: {module}.{name}"
    assert all(name.startswith("plot_") for module, name in used if module == "plotting")
