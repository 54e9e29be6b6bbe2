"""The documentation stays true to the tree: every module is placed in docs/architecture.md,
every docs/ page the code or the docs name exists, the README stays one page, and no test skips
itself on a module of the package (which would hide it when the module moves)."""

import pathlib
import re

REPO = pathlib.Path(__file__).resolve().parents[1]
MODULE_FOLDERS = (REPO / "rcpo_jax" / "core", REPO / "rcpo_jax" / "host", REPO / "envs")
SCANNED_SUFFIXES = (".py", ".md", ".json", ".sh", ".toml", ".ipynb", ".cff")


def _tree_files():
    skip = {".git", ".venv", ".venv-ci", "build", ".whl"}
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
    assert sum(len(p.read_text().split()) for p in (REPO / "docs").glob("*.md")) < 10_000


def test_no_test_skips_itself_on_a_module_of_the_package():
    offenders = [
        p.name for p in (REPO / "tests").glob("*.py") if re.search(r"importorskip\(\s*[\"']rcpo_jax", p.read_text())
    ]
    assert offenders == []
