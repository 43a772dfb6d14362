"""The package layers (docs/architecture.md) only point down: no module imports a module of a
higher layer, and the world package (``mjx_env``) imports nothing of ``dippest_jax``. Every
import counts, function-local ones too."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# lowest first; a module may import its own layer and the ones before it
LAYERS = (
    ("base", ("dippest_jax._checks", "dippest_jax.exec", "dippest_jax.parallel")),
    ("networks", ("dippest_jax.model",)),
    ("diffusion", ("dippest_jax.diffusion",)),
    ("io", ("dippest_jax.io",)),
    ("planning", ("dippest_jax.planning",)),
    ("training", ("dippest_jax.training",)),
    ("closed loop", ("dippest_jax.sim",)),
    ("command line", ("dippest_jax.cli",)),
)


def layer_of(module: str) -> int | None:
    for i, (_, prefixes) in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    return None


def imports(path: Path, module: str) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the importing package
                pkg = module.split(".")[: -node.level]
                base = ".".join(pkg + ([base] if base else []))
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names}  # "from pkg import module"
    return out


def modules(package: str):
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        yield name, path


def test_every_module_has_a_layer():
    loose = [m for m, _ in modules("dippest_jax") if m != "dippest_jax" and layer_of(m) is None]
    assert not loose, f"modules outside every layer (add them to LAYERS): {loose}"


def test_layers_only_point_down():
    bad = []
    for mod, path in modules("dippest_jax"):
        own = layer_of(mod)
        if own is None:  # the package's front door re-exports the planner
            continue
        for imp in imports(path, mod):
            other = layer_of(imp)
            if other is not None and other > own:
                bad.append(f"{mod} ({LAYERS[own][0]}) imports {imp} ({LAYERS[other][0]})")
    assert not bad, "imports that point up:\n" + "\n".join(sorted(set(bad)))


def test_the_world_imports_nothing_of_dippest_jax():
    bad = [
        f"{mod} imports {imp}"
        for mod, path in modules("mjx_env")
        for imp in imports(path, mod)
        if imp == "dippest_jax" or imp.startswith("dippest_jax.")
    ]
    assert not bad, "\n".join(sorted(set(bad)))


def test_no_module_global_is_assigned_after_import():
    """Execution choices are static config (dippest_jax.exec), never module state: no function
    declares a ``global``, calls ``globals()`` or assigns an attribute of an imported module."""
    bad = []
    for package in ("dippest_jax", "mjx_env"):
        for mod, path in modules(package):
            tree = ast.parse(path.read_text())
            imported = {
                (a.asname or a.name).split(".")[0]
                for n in ast.walk(tree)
                if isinstance(n, ast.Import | ast.ImportFrom)
                for a in n.names
            }
            for node in ast.walk(tree):
                if isinstance(node, ast.Global):
                    bad.append(f"{mod}: global {', '.join(node.names)}")
                elif isinstance(node, ast.Call) and getattr(node.func, "id", None) == "globals":
                    bad.append(f"{mod}: globals()")
                elif isinstance(node, ast.Assign | ast.AugAssign):
                    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                    for t in targets:
                        if (
                            isinstance(t, ast.Attribute)
                            and getattr(t.value, "id", None) in imported
                        ):
                            bad.append(f"{mod}: assigns {t.value.id}.{t.attr}")
    assert not bad, "\n".join(bad)
