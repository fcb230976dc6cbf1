"""The package's shape (issue 26's "done when"), read from the source with `ast`, every
import counted, those inside functions too:

- no module imports one of a higher layer (errors and host utilities < config, recipes and
  the registries < sim < data < model < rollout < experiment < run);
- no two files import each other, directly or round a longer circle;
- no file in `stagejax/` is over 600 lines;
- at most 30 function-local imports of the project's own modules, each with its reason in a
  comment on its line or the line above (imports that guard an optional extra, marked
  `optional extra`, are not counted).

`python tests/test_layering.py` prints the figures.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "stagejax"
MAX_LINES = 600
MAX_LOCAL_IMPORTS = 30

# the layer of each top-level name under stagejax/ (lower may not import higher)
LAYERS = {
    "errors": 0, "_host": 0, "_optional": 0, "_registry": 0,
    "config": 1, "interface_registry": 1, "task_registry": 1, "corpus_registry": 1, "recipes": 1,
    "sim": 2, "data": 3, "model": 4, "rollout": 5, "experiment": 6,
    "run": 7, "__main__": 7, "__init__": 7,
}


def modules() -> dict[str, Path]:
    """Dotted module name -> file, for every .py under stagejax/."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def layer(module: str) -> int:
    parts = module.split(".")
    return LAYERS["__init__"] if len(parts) == 1 else LAYERS[parts[1]]


def _resolve(importer: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = importer.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


class Import:
    def __init__(self, target: str, line: int, local: bool, reason: str):
        self.target, self.line, self.local, self.reason = target, line, local, reason


def imports_of(name: str, path: Path, known: dict[str, Path]) -> list[Import]:
    """The project modules `name` imports, each with where and why."""
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src)
    is_package = path.name == "__init__.py"
    found: list[Import] = []

    def comment(lineno: int, end: int) -> str:
        texts = [lines[i - 1] for i in range(lineno, end + 1)]
        if lineno >= 2 and lines[lineno - 2].strip().startswith("#"):
            texts.append(lines[lineno - 2])
        return " ".join(t.split("#", 1)[1].strip() for t in texts if "#" in t)

    def visit(node, local: bool):
        for child in ast.iter_child_nodes(node):
            inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                targets = []
                if isinstance(child, ast.Import):
                    targets = [a.name for a in child.names]
                else:
                    mod = _resolve(name, is_package, child)
                    for a in child.names:
                        sub = f"{mod}.{a.name}"
                        targets.append(sub if sub in known else mod)
                why = comment(child.lineno, child.end_lineno or child.lineno)
                for t in targets:
                    if t == "stagejax" or t.startswith("stagejax."):
                        while t not in known and "." in t:
                            t = t.rsplit(".", 1)[0]
                        found.append(Import(t, child.lineno, local, why))
            visit(child, inner)

    visit(tree, False)
    return found


def graph():
    known = modules()
    return known, {n: imports_of(n, p, known) for n, p in known.items()}


def upward_imports(known, edges) -> list[str]:
    bad = []
    for n, imps in edges.items():
        for i in imps:
            if i.target != n and layer(i.target) > layer(n) and i.target != "stagejax":
                bad.append(f"{n}:{i.line} imports {i.target} (layer {layer(i.target)} > {layer(n)})")
    return bad


def cycles(known, edges) -> list[list[str]]:
    """Strongly connected components of more than one file (Tarjan)."""
    adj = {n: sorted({i.target for i in imps if i.target != n}) for n, imps in edges.items()}
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(10000)

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in adj.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in adj:
        if v not in index:
            strong(v)
    return out


def long_files(known) -> list[str]:
    return [f"{p.relative_to(PKG.parent)}: {n} lines" for p in known.values()
            if (n := len(p.read_text().splitlines())) > MAX_LINES]


def local_imports(edges) -> list[tuple[str, Import]]:
    return [(n, i) for n, imps in edges.items() for i in imps
            if i.local and "optional extra" not in i.reason]


# ----------------------------------------------------------------------------- tests


def test_the_layer_map_knows_every_top_level_module():
    known = modules()
    assert known, "no modules found under stagejax/"
    for n in known:
        layer(n)  # a KeyError names a new top-level module without a layer


def test_no_module_imports_a_higher_layer():
    known, edges = graph()
    assert upward_imports(known, edges) == []


def test_no_import_circle_between_files():
    known, edges = graph()
    assert cycles(known, edges) == []


def test_no_file_over_600_lines():
    assert long_files(modules()) == []


def test_function_local_project_imports_are_few_and_explained():
    _, edges = graph()
    local = local_imports(edges)
    unexplained = [f"{n}:{i.line} {i.target}" for n, i in local if not i.reason]
    assert unexplained == []
    assert len(local) <= MAX_LOCAL_IMPORTS, [f"{n}:{i.line} {i.target}" for n, i in local]


def test_the_checker_sees_an_upward_import_a_circle_and_a_local_import(tmp_path):
    # the checks above can fail: a made-up edge list trips each of them
    fake = {"stagejax.sim.a": [Import("stagejax.experiment.b", 3, True, "")],
            "stagejax.experiment.b": [Import("stagejax.sim.a", 1, False, "")]}
    known = dict.fromkeys(fake, Path("x.py"))
    assert upward_imports(known, fake) == [
        "stagejax.sim.a:3 imports stagejax.experiment.b (layer 6 > 2)"]
    assert cycles(known, fake) == [["stagejax.experiment.b", "stagejax.sim.a"]]
    assert [n for n, _ in local_imports(fake)] == ["stagejax.sim.a"]


if __name__ == "__main__":
    known, edges = graph()
    up, circ, long_, local = (upward_imports(known, edges), cycles(known, edges),
                              long_files(known), local_imports(edges))
    print(f"modules {len(known)}; upward imports {len(up)}; circles {len(circ)}; "
          f"files over {MAX_LINES} lines {len(long_)}; function-local project imports "
          f"{len(local)} ({sum(not i.reason for _, i in local)} without a reason)")
    for line in up:
        print("  up:", line)
    for c in circ:
        print("  circle:", " <-> ".join(c))
    for line in long_:
        print("  long:", line)
    if "-v" in sys.argv:
        for n, i in local:
            print(f"  local: {n}:{i.line} -> {i.target}  # {i.reason}")
