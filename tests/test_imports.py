"""The import graph of rcpo_jax and its envs (read with ``ast``, nothing imported): every import
of the package's own modules is at the top of its file, and no module imports itself back; and
importing them prints nothing. The repository's envs/ folder is the package ``rcpo_jax.envs``."""

import ast
import os
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = {"rcpo_jax": REPO / "rcpo_jax", "rcpo_jax.envs": REPO / "envs"}
# Deferred on purpose: listing envs and costs must not import Brax (test_envs checks it), and
# these env modules import it; the registry loads them when an env is built.
ALLOWED_LOCAL = {"rcpo_jax.envs.registry": {"rcpo_jax.envs.mars_rover", "rcpo_jax.envs.tiny", "rcpo_jax.envs.wrappers"}}


def _modules():
    """``{dotted name: path}`` of every module of the packages."""
    out = {}
    for package, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = package.split(".") + list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out.setdefault(".".join(parts), path)
    return out


def _imported(node: ast.AST, modules, importer: str = "", is_package: bool = False) -> set:
    """The package modules an ``import`` / ``from ... import`` statement of module ``importer``
    names (relative imports resolved against its package)."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names if a.name.split(".")[0] == "rcpo_jax"}
    if isinstance(node, ast.ImportFrom) and node.level > 0:
        base = importer.split(".")[: len(importer.split(".")) - node.level + (1 if is_package else 0)]
        module = ".".join(base + ([node.module] if node.module else []))
        return {f"{module}.{a.name}" if f"{module}.{a.name}" in modules else module for a in node.names}
    if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.split(".")[0] == "rcpo_jax":
        # ``from pkg import name``: the submodule pkg.name where there is one, else pkg itself
        return {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module for a in node.names}
    return set()


def _graph():
    """``({module: the package modules it imports anywhere}, [(module, line, imported)] of the
    imports inside functions)``, less ``ALLOWED_LOCAL``."""
    modules = _modules()
    edges, local = {}, []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        package = path.name == "__init__.py"
        edges[name] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for inner in ast.walk(node):
                    for target in _imported(inner, modules, name, package):
                        if target not in ALLOWED_LOCAL.get(name, ()):
                            local.append((name, inner.lineno, target))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                edges[name] |= _imported(node, modules, name, package)
    for name in edges:
        edges[name] -= ALLOWED_LOCAL.get(name, set())
    return edges, local


def test_no_function_local_import_of_the_packages_own_modules():
    _, local = _graph()
    assert local == [], "imports inside functions (move them to the top of the file): " + ", ".join(
        f"{m}:{line} imports {t}" for m, line, t in local
    )


def test_the_packages_modules_import_each_other_without_a_cycle():
    edges, _ = _graph()
    state, path, cycles = {}, [], []

    def visit(name):
        state[name] = "open"
        path.append(name)
        for target in sorted(edges.get(name, ())):
            if target == name:
                continue
            if state.get(target) == "open":
                cycles.append(path[path.index(target) :] + [target])
            elif target not in state:
                visit(target)
        path.pop()
        state[name] = "done"

    for name in sorted(edges):
        if name not in state:
            visit(name)
    # A package's __init__ importing its own submodules is not a cycle of the layout.
    cycles = [c for c in cycles if not any(b.startswith(a + ".") for a, b in zip(c, c[1:]))]
    assert cycles == [], "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_device_core_imports_nothing_of_the_host_side_but_its_cpu_helpers():
    edges, _ = _graph()
    core = {name: targets for name, targets in edges.items() if name.startswith("rcpo_jax.core")}
    wrong = {
        name: sorted(t for t in targets if t.startswith("rcpo_jax.host") and t != "rcpo_jax.host.cpu")
        for name, targets in core.items()
    }
    assert not any(wrong.values()), wrong


def test_importing_the_packages_and_making_an_mjx_env_prints_no_warp_probe_lines():
    """mujoco-mjx prints "Failed to import warp" (and mujoco_warp) when warp-lang is not
    installed; rcpo_jax.envs imports MJX with those two lines dropped (envs/quiet_mjx.py)."""
    code = "from rcpo_jax import envs\nenvs.make('swimmer', cost='torque')\nprint('made')\n"
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
        env={**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO)},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "made" in done.stdout
    assert "Failed to import" not in done.stdout + done.stderr


def test_a_users_own_envs_package_does_not_shadow_rcpo_jax_envs(tmp_path):
    """The envs install as ``rcpo_jax.envs`` (pyproject maps the repository's envs/ there), so a
    project with its own top-level ``envs`` package imports both."""
    (tmp_path / "envs").mkdir()
    (tmp_path / "envs" / "__init__.py").write_text("mine = True\n")
    code = (
        "import envs\nfrom rcpo_jax import envs as rcpo_envs\n"
        "assert envs.mine and not hasattr(envs, 'make')\n"
        "assert callable(rcpo_envs.make) and 'bandit' in rcpo_envs.list_envs()\nprint('both')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO)},
    )
    assert done.returncode == 0 and "both" in done.stdout, done.stderr[-2000:]
    pyproject = (REPO / "pyproject.toml").read_text()
    assert '"rcpo_jax.envs" = "envs"' in pyproject and '"envs"]' not in pyproject
