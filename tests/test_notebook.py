"""notebooks/quickstart.ipynb must keep working: its code cells are executed in order, in one
namespace, with the parameters ``TINY = True`` (a tiny bandit config, seconds on a CPU) and
``OUT_DIR`` set after its ``parameters`` cell, as papermill does. Its saved outputs are checked
for what a reader on the web needs (a plot, a run of every cell), never compared.

No Jupyter is needed: the .ipynb JSON is parsed and each code cell ``exec``'d, skipping IPython
shell/magic lines (``!cmd``, ``%magic``); ``IPython.display`` is stubbed when IPython is absent.
"""

import contextlib
import io
import json
import pathlib
import re
import subprocess
import sys
import types

import pytest

NOTEBOOK = pathlib.Path(__file__).resolve().parent.parent / "notebooks" / "quickstart.ipynb"
MAX_BYTES = 300_000
"""The notebook with its saved outputs stays small enough to read and diff."""


def code_cells(path: pathlib.Path):
    """``(source, tags)`` of each code cell, shell/magic lines removed."""
    notebook = json.loads(path.read_text())
    assert notebook["nbformat"] == 4
    cells = []
    for cell in notebook["cells"]:
        if cell["cell_type"] != "code":
            continue
        lines = "".join(cell["source"]).splitlines()
        source = "\n".join(line for line in lines if not line.lstrip().startswith(("!", "%")))
        cells.append((source, cell["metadata"].get("tags", [])))
    return cells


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


def test_notebook_opens_with_a_colab_badge_of_its_repository_and_a_parameters_cell():
    notebook = json.loads(NOTEBOOK.read_text())
    cells = code_cells(NOTEBOOK)
    text = "\n".join(source for source, _ in cells)
    assert "rcpo_jax.make_train(cfg)" in text and "IN_COLAB" in text
    (repository,) = re.findall(r'^REPOSITORY = "([\w.-]+/[\w.-]+)"', text, re.MULTILINE)
    first = "".join(notebook["cells"][0]["source"])
    badge = f"https://colab.research.google.com/github/{repository}/blob/main/notebooks/quickstart.ipynb"
    assert first.startswith("[![Open In Colab](https://colab.research.google.com/assets/colab-badge.svg)]")
    assert f"]({badge})" in first.splitlines()[0]
    assert "git+https://github.com/{REPOSITORY}.git" in text  # the install cell's source
    parameters = [source for source, tags in cells if "parameters" in tags]
    assert len(parameters) == 1 and re.search(r"^TINY = ", parameters[0], re.MULTILINE)
    assert "RCPO_QUICKSTART" not in NOTEBOOK.read_text()  # the switch is a parameter, not an env var


def test_saved_outputs_are_one_whole_run_with_the_curves_and_small():
    assert NOTEBOOK.stat().st_size < MAX_BYTES
    code = [c for c in json.loads(NOTEBOOK.read_text())["cells"] if c["cell_type"] == "code"]
    assert [c["execution_count"] for c in code] == list(range(1, len(code) + 1))  # in order, none skipped
    outputs = [o for c in code for o in c["outputs"]]
    assert not [o for o in outputs if o["output_type"] == "error"]
    assert sum("image/png" in o.get("data", {}) for o in outputs) == 1  # the learning curves
    printed = json.dumps(outputs)
    assert "violation rate" in printed and "alpha 0.35" in printed
    assert not re.search(r"/(work|home|tmp|root|Users)/", printed)  # no paths of the machine that ran it


def test_quickstart_runs_end_to_end_with_tiny_sizes(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "path", list(sys.path))  # the install cell puts the checkout first

    def no_install(*args, **kwargs):
        raise AssertionError(f"the install cell ran {args} in a checkout with rcpo-jax importable")

    monkeypatch.setattr(subprocess, "run", no_install)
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
        for index, (source, tags) in enumerate(code_cells(NOTEBOOK)):
            if "parameters" in tags:  # papermill's injected cell comes right after this one
                source += f"\nTINY = True\nOUT_DIR = {str(tmp_path)!r}"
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
