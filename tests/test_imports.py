"""The import graph of rcpo_jax and envs (read with ``ast``, nothing imported): every import of
the packages' own modules is at the top of its file, and no module imports itself back; and
importing them prints nothing."""

import ast
import os
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("rcpo_jax", "envs")
# Deferred on purpose: listing envs and costs must not import Brax (test_envs checks it), and
# these env modules import it; the registry loads them when an env is built.
ALLOWED_LOCAL = {"envs.registry": {"envs.mars_rover", "envs.tiny", "envs.wrappers"}}


def _modules():
    """``{dotted name: path}`` of every module of the packages."""
    out = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imported(node: ast.AST, modules) -> set:
    """The package modules an ``import`` / ``from ... import`` statement names."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names if a.name.split(".")[0] in PACKAGES}
    if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
            and node.module.split(".")[0] in PACKAGES:
        # ``from pkg import name``: the submodule pkg.name where there is one, else pkg itself
        return {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                for a in node.names}
    return set()


def _graph():
    """``({module: the package modules it imports anywhere}, [(module, line, imported)] of the
    imports inside functions)``, less ``ALLOWED_LOCAL``."""
    modules = _modules()
    edges, local = {}, []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        edges[name] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for inner in ast.walk(node):
                    for target in _imported(inner, modules):
                        if target not in ALLOWED_LOCAL.get(name, ()):
                            local.append((name, inner.lineno, target))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                edges[name] |= _imported(node, modules)
    for name in edges:
        edges[name] -= ALLOWED_LOCAL.get(name, set())
    return edges, local


def test_no_function_local_import_of_the_packages_own_modules():
    _, local = _graph()
    assert local == [], "imports inside functions (move them to the top of the file): " + ", ".join(
        f"{m}:{line} imports {t}" for m, line, t in local)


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
                cycles.append(path[path.index(target):] + [target])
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
    wrong = {name: sorted(t for t in targets if t.startswith("rcpo_jax.host") and t != "rcpo_jax.host.cpu")
             for name, targets in core.items()}
    assert not any(wrong.values()), wrong


def test_importing_the_packages_and_making_an_mjx_env_prints_no_warp_probe_lines():
    """mujoco-mjx prints "Failed to import warp" (and mujoco_warp) when warp-lang is not
    installed; envs imports MJX with those two lines dropped (envs.quiet_mjx)."""
    code = "import rcpo_jax, envs\nenvs.make('swimmer', cost='torque')\nprint('made')\n"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          cwd=REPO, env={**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO)})
    assert done.returncode == 0, done.stderr[-2000:]
    assert "made" in done.stdout
    assert "Failed to import" not in done.stdout + done.stderr
