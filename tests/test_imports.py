"""The import graph of rcpo_jax and its envs (read with ``ast``, nothing imported). The layers,
lowest first: ``rcpo_jax.core`` (the device-side algorithm) < ``rcpo_jax.envs`` (the repository's
envs/ folder) < ``rcpo_jax.host`` < the package face ``rcpo_jax``; a module imports only from its
own layer or those below, every import of the package's own modules is at the top of its file
(but the lazy tables of names, ``_LAZY``, which count as imports here), and no module imports
itself back. Importing the face loads no host module; importing the packages prints nothing."""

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


def _lazy(tree: ast.AST, modules) -> set:
    """The package modules a module names in a string (its ``_LAZY`` table of names, an
    ``importlib.import_module`` argument): imported on first use, so edges of the graph too."""
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and n.value in modules}


def _graph():
    """``({module: the package modules it imports anywhere, lazily too}, [(module, line, imported)]
    of the import statements inside functions)``, less ``ALLOWED_LOCAL``."""
    modules = _modules()
    edges, local = {}, []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        package = path.name == "__init__.py"
        edges[name] = _lazy(tree, modules)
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


LAYERS = ("rcpo_jax.core", "rcpo_jax.envs", "rcpo_jax.host", "rcpo_jax")
"""Lowest first; the face ``rcpo_jax`` is the package's own ``__init__``."""


def _layer(module: str) -> int:
    return next(i for i, layer in enumerate(LAYERS) if module == layer or module.startswith(layer + "."))


def test_every_layer_imports_only_its_own_and_those_below():
    """core imports only core; envs the core and envs; the host no name of the face (a submodule
    such as ``from rcpo_jax import envs`` is its layer's module, not the face)."""
    edges, _ = _graph()
    assert {_layer(name) for name in edges} == set(range(len(LAYERS)))
    upward = sorted(
        f"{name} -> {target}" for name, targets in edges.items() for target in targets if _layer(target) > _layer(name)
    )
    assert upward == [], "imports from a lower layer up: " + ", ".join(upward)


def test_the_names_the_core_and_the_envs_both_hold_agree():
    """The config's choices of ``constraint`` and ``physics_impl`` are the core's (it imports no
    env module); the registry and ``envs.physics`` check the same names."""
    from rcpo_jax.core import config
    from rcpo_jax.envs import physics, registry

    assert config.CONSTRAINTS == registry.CONSTRAINTS
    assert config.PHYSICS_IMPLS == physics.PHYSICS_IMPLS


def _python(code: str, *flags: str, cwd=REPO) -> str:
    """The stdout of ``python FLAGS -c CODE`` with the checkout on ``PYTHONPATH``."""
    done = subprocess.run(
        [sys.executable, *flags, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env={**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO)},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_importing_the_face_loads_no_host_module_and_no_jax():
    code = (
        "import sys\nimport rcpo_jax\n"
        "print(sorted(m for m in sys.modules if m.startswith(('rcpo_jax.host', 'rcpo_jax.envs', 'jax', 'brax'))))\n"
    )
    assert _python(code).split() == ["[]"]
    # a name of the face loads its layer then, and one of the host loads the host
    code = (
        "import sys\nimport rcpo_jax\nrcpo_jax.RCPOConfig\n"
        "print(any(m.startswith('rcpo_jax.host') for m in sys.modules))\n"
        "rcpo_jax.load_policy\nprint('rcpo_jax.host.checkpoints' in sys.modules)\n"
    )
    assert _python(code).split() == ["False", "True"]


def test_a_checkout_with_no_install_finds_rcpo_jax_envs_through_its_symlink():
    """``rcpo_jax/envs`` is a relative symlink to the repository's envs/ (pyproject maps the same
    folder there in an install): the import system finds it with nothing installed (``-S``: no
    site-packages, so no editable install's finder either)."""
    link = REPO / "rcpo_jax" / "envs"
    assert link.is_symlink() and os.readlink(link) == "../envs"
    code = "import importlib.util\nprint(importlib.util.find_spec('rcpo_jax.envs').origin)\n"
    origin = pathlib.Path(_python(code, "-S").strip())
    assert origin == REPO / "rcpo_jax" / "envs" / "__init__.py" and origin.resolve() == REPO / "envs" / "__init__.py"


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
