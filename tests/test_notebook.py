"""notebooks/quickstart.ipynb must keep working: its code cells are executed in order, in one
namespace, with ``RCPO_QUICKSTART_TINY=1`` (a tiny bandit config, seconds on a CPU).

No Jupyter is needed: the .ipynb JSON is parsed and each code cell ``exec``'d, skipping IPython
shell/magic lines (``!cmd``, ``%magic``); ``IPython.display`` is stubbed when IPython is absent.
"""

import contextlib
import io
import json
import pathlib
import sys
import types

import pytest

NOTEBOOK = pathlib.Path(__file__).resolve().parent.parent / "notebooks" / "quickstart.ipynb"


def code_cells(path: pathlib.Path):
    """The code cells' sources, shell/magic lines removed."""
    notebook = json.loads(path.read_text())
    assert notebook["nbformat"] == 4
    sources = []
    for cell in notebook["cells"]:
        if cell["cell_type"] != "code":
            continue
        lines = "".join(cell["source"]).splitlines()
        sources.append("\n".join(line for line in lines if not line.lstrip().startswith(("!", "%"))))
    return sources


def _display_stub(shown):
    module = types.ModuleType("IPython.display")

    class _Shown:
        def __init__(self, data=None, filename=None, **kwargs):
            self.data, self.filename = data, filename

    module.HTML = type("HTML", (_Shown,), {})
    module.Image = type("Image", (_Shown,), {})
    module.Video = type("Video", (_Shown,), {})
    module.display = lambda *objects: shown.extend(objects)
    return module


def test_notebook_is_clean_json_without_stored_outputs():
    notebook = json.loads(NOTEBOOK.read_text())
    code = [c for c in notebook["cells"] if c["cell_type"] == "code"]
    assert code and all(c["outputs"] == [] and c["execution_count"] is None for c in code)
    text = "".join("".join(c["source"]) for c in code)
    assert "rcpo_jax.make_train(cfg)" in text and "IN_COLAB" in text


def test_quickstart_runs_end_to_end_with_tiny_sizes(tmp_path, monkeypatch):
    monkeypatch.setenv("RCPO_QUICKSTART_TINY", "1")
    monkeypatch.setenv("RCPO_QUICKSTART_OUT", str(tmp_path))
    shown = []
    try:
        import IPython.display as display_module

        monkeypatch.setattr(display_module, "display", lambda *objects: shown.extend(objects))
    except ImportError:
        stand_in = types.ModuleType("IPython")
        stand_in.__path__ = []  # a package, so that ``import IPython.display`` resolves
        stand_in.version_info = (99, 0)  # matplotlib reads it (and then leaves IPython alone)
        monkeypatch.setitem(sys.modules, "IPython", stand_in)
        monkeypatch.setitem(sys.modules, "IPython.display", _display_stub(shown))
    namespace = {"__name__": "__quickstart__"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        for index, source in enumerate(code_cells(NOTEBOOK)):
            try:
                exec(compile(source, f"{NOTEBOOK.name}[code cell {index}]", "exec"), namespace)
            except Exception as error:
                pytest.fail(f"code cell {index} failed: {type(error).__name__}: {error}\n{source}")
    printed = out.getvalue()
    assert not namespace["IN_COLAB"] and namespace["TINY"]
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "violation rate" in printed and "vs alpha 0.25" in printed
    assert "no physics pipeline" in printed  # the bandit: the render cell explains itself
    assert all(f"alpha {a}" in printed for a in ("0.15", "0.25", "0.35"))
    assert len(shown) == 1  # the curves
    assert namespace["sweep_metrics"]["lagrange_multiplier"].shape == (3, namespace["cfg"].num_iterations)
