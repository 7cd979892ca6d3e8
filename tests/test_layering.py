"""lapdrake's import graph: no cycles, and no module importing from a layer above its own.

The layers (docs/layering.md), lowest first. A module belongs to the layer of the longest prefix that
names it; imports inside functions count the same as top-level ones (a deferred import is still a
dependency, only a hidden one).
"""

import ast
import pathlib

REPO = pathlib.Path(__file__).resolve().parents[1]

LAYERS = (
    ("values and contract", ("lapdrake", "lapdrake.atomic_files", "lapdrake.contract", "lapdrake.resources", "lapdrake.yaml_io",
                             "lapdrake.escaping",
                             "lapdrake.latency", "lapdrake.phases", "lapdrake.chunks", "lapdrake.diagrams",
                             "lapdrake.models")),
    ("models and math", ("lapdrake.geometry", "lapdrake.surgeon_plan", "lapdrake.episode_runner",
                         "lapdrake.modeling", "lapdrake.logger", "lapdrake.hardware", "lapdrake.corpus",
                         "lapdrake.recording", "lapdrake.learning", "lapdrake.diagram_render",
                         "lapdrake.meshcat_screenshot", "lapdrake.meshcat_server")),
    ("systems", ("lapdrake.systems",)),
    ("stations", ("lapdrake.stations",)),
    ("builder", ("lapdrake.scenario", "lapdrake.builder")),
    ("applications", ("lapdrake.profiling", "lapdrake.simulation", "lapdrake.demos", "lapdrake.identify",
                      "lapdrake.lerobot_export",
                      "lapdrake.replay", "lapdrake.tasks", "lapdrake.evaluation", "lapdrake.hardware_run", "lapdrake.sim_driver",
                      "lapdrake.cli",
                      "lapdrake.apps")),
)


def _modules() -> dict:
    """Module name -> source file, for lapdrake and its mapped folders (apps → lapdrake.apps)."""
    found = {}
    for folder, package in (("lapdrake", "lapdrake"), ("apps", "lapdrake.apps")):
        for path in (REPO / folder).rglob("*.py"):
            parts = list(path.relative_to(REPO / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join([package, *parts])] = path
    return found


def import_graph() -> dict:
    """Module -> the lapdrake modules it imports (a `from pkg import name` counts pkg.name if a module)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                deps.update(f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                            for a in node.names)
        graph[name] = {d for d in deps if d in modules and d != name}
    return graph


def layer_of(module: str) -> int:
    best, layer = "", None
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > len(best):
                best, layer = prefix, index
    assert layer is not None, f"{module} is in no layer: add it to LAYERS and to docs/layering.md"
    return layer


def _find_cycle(graph: dict):
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == "open":
                return stack[stack.index(dep):] + [dep]
            if dep not in state:
                cycle = visit(dep)
                if cycle:
                    return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def _package(module: str) -> str:
    """The subpackage a module is in (lapdrake.corpus.export -> lapdrake.corpus); top-level modules alone."""
    parts = module.split(".")
    return ".".join(parts[:2])


def test_every_module_has_a_layer():
    for module in import_graph():
        layer_of(module)


def test_no_import_cycle_between_modules():
    assert _find_cycle(import_graph()) is None


def test_no_import_cycle_between_subpackages():
    packages = {}
    for module, deps in import_graph().items():
        packages.setdefault(_package(module), set()).update(
            _package(d) for d in deps if _package(d) != _package(module))
    packages.pop("lapdrake", None)  # the root package's __init__ imports nothing
    assert _find_cycle(packages) is None


def test_no_module_imports_from_a_higher_layer():
    upward = [f"{m} ({LAYERS[layer_of(m)][0]}) imports {d} ({LAYERS[layer_of(d)][0]})"
              for m, deps in sorted(import_graph().items()) for d in sorted(deps) if layer_of(d) > layer_of(m)]
    assert upward == []


def test_the_checker_sees_a_cycle():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def _control_imports_of_other_system_groups(graph: dict) -> list[str]:
    control = "lapdrake.systems.control"
    others = ("lapdrake.systems.sim", "lapdrake.systems.hardware", "lapdrake.stations")
    return [f"{m} imports {d}" for m, deps in sorted(graph.items())
            if m == control or m.startswith(control + ".")
            for d in sorted(deps) if any(d == o or d.startswith(o + ".") for o in others)]


def test_the_control_stack_imports_no_simulation_or_hardware_system():
    # The control stack is the same on every station (docs/design.md §1): it cannot lean on a system
    # that only a simulator or only the rig has.
    graph = import_graph()
    assert any(m.startswith("lapdrake.systems.control.") for m in graph)
    assert _control_imports_of_other_system_groups(graph) == []


def test_the_control_rule_sees_a_violation():
    graph = {"lapdrake.systems.control.chunk_executor": {"lapdrake.systems.sim.stage_monitor"}}
    assert _control_imports_of_other_system_groups(graph) == [
        "lapdrake.systems.control.chunk_executor imports lapdrake.systems.sim.stage_monitor"]
