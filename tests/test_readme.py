"""The README's Python examples run as written and do what their comments say."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)


def test_readme_examples_run() -> None:
    blocks = python_blocks()
    assert len(blocks) == 3
    quick: dict = {}
    exec(compile(blocks[0], "README quickstart", "exec"), quick)
    assert quick["path"].poses.shape[1] == 3 and quick["path"].length > 1.0
    assert quick["frame"].shape == (360, 480, 3) and quick["frame"].dtype == np.uint8
    policy: dict = {}
    exec(compile(blocks[1], "README policy", "exec"), policy)
    assert policy["info"]["termination"] == "goal_reached"
    shield: dict = {}
    exec(compile(blocks[2], "README shield", "exec"), shield)
    assert shield["info"].get("termination") not in ("distance_break", "angle_break")
    assert shield["info"]["shield"]["u_safe"].shape == (4,)


def test_ci_runs_the_readmes_two_set_up_commands() -> None:
    """``.ci/run`` is the README's set-up and test commands, as written, then the suite under another CPU's
    kernels and the reproducibility tests under AVX2's."""
    setup = re.search(r"## Set-up and tests.*?```bash\n(.*?)```", README.read_text(), flags=re.DOTALL)
    assert setup is not None
    commands = [line for line in setup.group(1).splitlines() if line.strip()]
    assert len(commands) == 2
    assert "-c constraints.txt" in commands[0]  # the versions the committed results were checked with
    ci = [line for line in (README.parent / ".ci" / "run").read_text().splitlines() if line and line[0] != "#"]
    assert commands[0] in ci and ci.index(commands[0]) < ci.index(commands[1] + " -ra")
    kernels = (
        "ATEN_CPU_CAPABILITY=default MKL_ENABLE_INSTRUCTIONS=SSE4_2 OPENBLAS_CORETYPE=Prescott NPY_DISABLE_CPU_FEATURES=X86_V3"
        " GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4,-AVX"
    )
    assert any(line.startswith(kernels + " " + commands[1]) and "reproduce" not in line for line in ci), ci
    assert any(line.startswith("ATEN_CPU_CAPABILITY=avx2 " + commands[1]) and "reproduce" in line for line in ci), ci


def constraint_pins(file: str) -> dict[str, str]:
    """The pins of a constraints file at the repository's root, by canonical name: every line but comments is
    one exact ``name==version``, each package pinned once."""
    from packaging.utils import canonicalize_name

    lines = [line for line in (README.parent / file).read_text().splitlines() if line and line[0] != "#"]
    pins: dict[str, str] = {}
    for line in lines:
        name, _, version = line.partition("==")
        assert version and " " not in line, f"{file}: not an exact pin: {line!r}"
        assert canonicalize_name(name) not in pins, f"{file}: {name} pinned twice"
        pins[canonicalize_name(name)] = version
    return pins


def test_constraints_pin_every_dependency_within_setup_py() -> None:
    """``constraints.txt`` (the versions the committed results were checked with, docs/reproducibility.md) pins
    each package once, exactly, and pins every requirement of the package and its extras to a version that
    setup.py's own bounds accept: a dependency added to setup.py without a pin fails here."""
    import importlib.metadata

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    pins = constraint_pins("constraints.txt")
    requirements = [Requirement(r) for r in importlib.metadata.requires("trolley-env") or []]
    assert len(requirements) > 20
    for req in requirements:
        name = canonicalize_name(req.name)
        if name == "torch":  # pinned in the README's set-up command itself
            continue
        assert name in pins, f"{req.name} (setup.py) has no pin in constraints.txt"
        assert req.specifier.contains(pins[name]), f"constraints.txt pins {req.name}=={pins[name]}, setup.py: {req}"
    guide = (README.parent / "docs" / "reproducibility.md").read_text()
    assert 'python -m pip install torch==2.13.0 -c constraints.txt -e ".[rl,test,docs]"' in guide


def test_the_lowest_versions_are_setup_pys_lower_bounds() -> None:
    """``constraints-min.txt`` pins each requirement of the package and its ``rl``, ``real``, ``scale`` and
    ``test`` extras to its lower bound in setup.py (the environment docs/reproducibility.md runs the suite in),
    but those the file names as not tried at their floor: a bound raised or added without it fails here."""
    import importlib.metadata

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
    from packaging.version import Version

    text = (README.parent / "constraints-min.txt").read_text()
    pins = {name: Version(version) for name, version in constraint_pins("constraints-min.txt").items()}
    untried = {"torch", "tensorboard", "pytest", "pytest-timeout", "psutil"}  # the file's own list
    assert all(name in text for name in untried)
    floors: dict[str, set[Version]] = {}
    for req in map(Requirement, importlib.metadata.requires("trolley-env") or []):
        if req.marker is not None and req.marker.evaluate({"extra": "docs"}):
            continue
        name = canonicalize_name(req.name)
        if name in untried:
            continue
        lower = [Version(s.version) for s in req.specifier if s.operator == ">="]
        assert len(lower) == 1, f"setup.py: {req} needs one lower bound"
        floors.setdefault(name, set()).update(lower)
        assert req.specifier.contains(str(pins.get(name, lower[0]))), f"{req} refuses its floor {pins.get(name)}"
    assert floors == {name: {version} for name, version in pins.items()}
    guide = (README.parent / "docs" / "reproducibility.md").read_text()
    assert "-c constraints-min.txt" in guide


def test_the_real_extra_has_every_package_the_robot_link_imports() -> None:
    """``pip install -e ".[real]"`` is all a lab installs (docs/real-robots.md): every third-party package a
    module of ``trolley_env.real`` imports, function bodies included, is a requirement of the package or of
    its ``real`` extra (``bag_recover``'s ``mcap`` once was in ``test`` only)."""
    import ast
    import importlib.metadata
    import sys

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    imported: set[str] = set()
    for module in (README.parent / "trolley_env" / "real").glob("*.py"):
        for node in ast.walk(ast.parse(module.read_text())):
            if isinstance(node, ast.Import):
                imported.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                imported.add(node.module.split(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - {"trolley_env", "__future__"}
    distributions = importlib.metadata.packages_distributions()
    needed = {canonicalize_name(d) for name in third_party for d in distributions[name]}
    requirements = [Requirement(r) for r in importlib.metadata.requires("trolley-env") or []]
    allowed = {canonicalize_name(r.name) for r in requirements
               if r.marker is None or r.marker.evaluate({"extra": "real"})}
    assert needed and needed <= allowed, sorted(needed - allowed)
