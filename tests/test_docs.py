"""The documentation stays true to the tree: every module is placed in docs/architecture.md,
every docs/ page the code or the docs name exists, the README stays one page, and no test skips
itself on a module of the package (which would hide it when the module moves)."""

import pathlib
import re

import pytest

from rcpo_jax import RCPOConfig

REPO = pathlib.Path(__file__).resolve().parents[1]
MODULE_FOLDERS = (REPO / "rcpo_jax" / "core", REPO / "rcpo_jax" / "host", REPO / "envs")
SCANNED_SUFFIXES = (".py", ".md", ".json", ".sh", ".toml", ".ipynb", ".cff")


def _tree_files():
    skip = {".git", ".venv", ".venv-ci", ".venv-safety-gym", "build", ".whl"}
    return [
        p
        for p in REPO.rglob("*")
        if p.is_file() and p.suffix in SCANNED_SUFFIXES and not skip & set(p.relative_to(REPO).parts)
    ]


def test_every_module_is_placed_in_the_architecture_page():
    page = (REPO / "docs" / "architecture.md").read_text()
    missing = [
        f"{folder.name}/{path.name}"
        for folder in MODULE_FOLDERS
        for path in sorted(folder.glob("*.py"))
        if path.stem != "__init__" and f"`{path.stem}`" not in page
    ]
    assert missing == [], f"modules docs/architecture.md does not name: {missing}"


def test_every_docs_page_named_in_the_tree_exists():
    named = {}
    for path in _tree_files():
        for match in re.findall(r"docs/[\w./-]+?\.(?:md|png|csv|json)", path.read_text(errors="replace")):
            named.setdefault(match, str(path.relative_to(REPO)))
    missing = {page: where for page, where in named.items() if not (REPO / page).exists()}
    assert missing == {}, f"pages named but absent (page: first file naming it): {missing}"


def test_the_readme_is_one_page_and_the_docs_stay_short():
    assert len((REPO / "README.md").read_text().split()) <= 1200
    assert sum(len(p.read_text().split()) for p in (REPO / "docs").glob("*.md")) < 10_900


def test_no_test_skips_itself_on_a_module_of_the_package():
    offenders = [
        p.name for p in (REPO / "tests").glob("*.py") if re.search(r"importorskip\(\s*[\"']rcpo_jax", p.read_text())
    ]
    assert offenders == []


def test_the_readmes_custom_env_snippet_runs_as_written():
    """The README's "Your own environment" block, run with its budget cut to 2 iterations: the
    env contract, the config and make_train it shows must work as written."""
    blocks = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    snippet = next(b for b in blocks if "class PushEnv" in b)
    assert "num_timesteps=100 * 2560" in snippet
    namespace = {}
    exec(compile(snippet.replace("num_timesteps=100 * 2560", "num_timesteps=2 * 2560"), "README.md", "exec"), namespace)
    assert namespace["metrics"]["constraint_estimate"].shape == (2,)
    assert namespace["cfg"].num_iterations == 2


def test_a_timescale_error_suggests_a_lambda_rate():
    """A config smaller than the defaults' 128 SGD updates per iteration (here 16) must state
    lambda_lr; the refusal says which value would do, and that value is accepted."""
    sizes = dict(num_envs=64, batch_size=64, num_minibatches=4, num_epochs=4, episode_length=1, unroll_length=1)
    small = dict(env="bandit", cost="square", num_timesteps=2560, **sizes)
    with pytest.raises(ValueError, match=r"lambda_lr \(eta1\)=0.0192 is not below .*e\.g\. lambda_lr=0\.0024"):
        RCPOConfig(**small)
    RCPOConfig(**small, lambda_lr=0.0024)
