"""Write the documentation's tables of measured results from the JSON in ``benchmarks/results/``.

Every table of numbers on the site is a Markdown snippet in ``docs/results/`` that this script writes and
the pages include (``--8<-- "results/NAME.md"``, pymdownx.snippets), so a number on a page is the number a
file holds. Nothing here runs a benchmark: it reads the committed JSON (and, for the PPO runs, the
``eval_history.csv`` and ``training_time.txt`` of ``benchmarks/results/ppo_runs/``) and formats it. One
table is not a measurement: the dependency layers, read from ``tests/test_layers.py``, which checks them.

    python docs/gen_results.py            # rewrite docs/results/*.md
    python docs/gen_results.py --check    # exit 1, naming each stale snippet and its source, if any differs

``tests/test_docs.py`` runs the check in-process. After a benchmark writes new JSON, run the script and
commit the snippets with the JSON. The script uses the standard library only.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any


def _tables(name: str = "result_tables") -> ModuleType:
    """``docs/NAME.py``, loaded from its file beside this one (these are scripts, not a package)."""
    path = Path(__file__).resolve().with_name(f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up; bench_tables imports result_tables
    spec.loader.exec_module(module)
    return module


T = _tables()
B = _tables("bench_tables")
P = _tables("ppo_tables")
ROOT, RESULTS, OUT, load = T.ROOT, T.RESULTS, T.OUT, T.load
robustness_table = T.robustness_table  # the tests call it directly


@dataclass(frozen=True)
class Snippet:
    """One generated file: its name under ``docs/results/``, its sources and how it is built."""

    name: str
    sources: tuple[str, ...]  # paths relative to the repository root
    build: Callable[[], str]


def _runs(*names: str) -> list[Path]:
    return [RESULTS / "ppo_runs" / n for n in names if (RESULTS / "ppo_runs" / n).is_dir()]


NOMINAL_RUNS = ("ppo_shielded_seed0", "ppo_shielded_seed1", "ppo_shielded_seed2", "ppo_seed0", "ppo_seed1",
                "ppo_seed2", "attempt1_ppo_shielded_seed0", "attempt2_reward_v2_seed0")
RANDOMIZED_RUNS = ("ppo_shielded_randomized_seed0", "ppo_shielded_randomized_seed1",
                   "ppo_shielded_randomized_seed2", "attempt3_randomized_paper_clf_seed0")


#: ``compare_runs.py``'s JSONs: the five-seed study retrained on an AVX-512 CPU against the committed study, and
#: its one run that differed retrained there with numpy's AVX2 loops
RERUNS = ("ppo_rerun_avx512", "ppo_rerun_avx512_numpy_avx2")

#: ``bench_reproducibility.py``'s JSONs: kernel settings on the AVX2 VM, that VM against the Intel Xeon's rows,
#: an AVX-512 AMD EPYC against the committed rows
REPRODUCIBILITY = ("reproducibility_kernels.json", "reproducibility_cpus.json", "reproducibility_avx512.json")

#: ``run_wall_time.py``'s JSONs of 1M-step runs, a row each, newest first.
TRAIN_WALL = ("train_wall_1M_4dbd77d.json", "train_wall_1M_9522802.json", "train_wall_1M_in_process.json",
              "train_wall_1M.json", "train_wall_1M_before.json")
#: ``bench_train.py``'s JSONs, a row each: each tree's own config (five times: 3bbed51 with the compiled snapshot
#: and 06e1bc3, the code of 2026-12-25, 0eb707a with the simple broadphase, e5a7c75, then 9522802 with the
#: compiled observation), the baseline's in both trees, then one revision's envs in worker processes against in
#: the training process.
TRAIN_SPEED = ("train_speed_3bbed51.json", "train_speed_06e1bc3.json", "train_speed_0eb707a.json", "train_speed.json",
               "train_speed_9522802.json", "train_speed_same_config.json", "train_speed_vec_env.json")
#: ``bench_env.py --baseline 8664a5b``'s run on the code of 2026-12-25, with the compiled snapshot (the speed
#: table's is 7d6a026's; the morning's, 06e1bc3, is quoted in the text)
ENV_SPEED_NOW = "env_speed_3bbed51.json"

#: The configs whose five independent seeds ``benchmarks/bench_ppo_seeds.py`` evaluated (issue 17), and
#: whether each trains and runs inside the shield (its tracker-alone row then did too).
SEED_CONFIGS = {"ppo_shielded": True, "ppo_shielded_randomized": True, "ppo": False}


def snippets() -> list[Snippet]:
    """Every generated file, with the JSON it comes from."""
    return [*_ppo_snippets(), *_benchmark_snippets()]


def _ppo_snippets() -> list[Snippet]:
    """The policies' pages: PPO runs, seed studies, shipped policies, the sweeps and the emulator rows."""
    r = "benchmarks/results/"
    return [
        Snippet("ppo_table.md", tuple(str(p.relative_to(ROOT)) for p in P.ppo_table_files()),
                lambda: P.ppo_table([load(p) for p in P.ppo_table_files()])),
        *[Snippet(f"ppo_seeds_{cfg}.md", (f"{r}ppo_seeds_{cfg}.json",),
                  lambda cfg=cfg: P.ppo_seeds_table(load(RESULTS / f"ppo_seeds_{cfg}.json"), SEED_CONFIGS[cfg]))
          for cfg in SEED_CONFIGS],
        Snippet("pretrained.md", ("agents/pretrained/",),
                lambda: P.pretrained_table([ROOT / "agents" / "pretrained" / n for n in P.PRETRAINED])),
        Snippet("ppo_attempts.md", (r + "ppo_runs/", r + "ppo_seeds_ppo_shielded.json"),
                lambda: P.ppo_attempts_table(_runs(*P.ATTEMPTS), load(RESULTS / "ppo_seeds_ppo_shielded.json"))),
        *[Snippet(f"{name}.md", (f"{r}{name}.json",), lambda name=name: P.rerun_table(load(RESULTS / f"{name}.json"), list(SEED_CONFIGS)))
          for name in RERUNS],
        Snippet("ppo_runs_nominal.md", (r + "ppo_runs/",), lambda: P.ppo_runs_table(_runs(*NOMINAL_RUNS))),
        Snippet("ppo_runs_randomized.md", (r + "ppo_runs/",), lambda: P.ppo_runs_table(_runs(*RANDOMIZED_RUNS))),
        Snippet("robustness.md", (r + "sweep_robustness/summary.json", "configs/sweeps/robustness.yaml"),
                lambda: T.robustness_table(load(RESULTS / "sweep_robustness" / "summary.json"), T.sweep_policy_order())),
        Snippet("sweep_throughput.md", (r + "sweep.json",),
                lambda: T.sweep_throughput_table(load(RESULTS / "sweep.json"))),
        Snippet("real_reference.md", (r + "real_reference.json",),
                lambda: T.real_table(load(RESULTS / "real_reference.json"))),
        Snippet("real_ppo_shielded.md", (r + "real_ppo_shielded.json",),
                lambda: T.real_table(load(RESULTS / "real_ppo_shielded.json"))),
        Snippet("real_ppo_shielded_randomized.md", (r + "real_ppo_shielded_randomized.json",),
                lambda: T.real_table(load(RESULTS / "real_ppo_shielded_randomized.json"))),
    ]


def _benchmark_snippets() -> list[Snippet]:
    """The benchmark pages: the reference stack, the modules, the env's and training's speed, reproducibility."""
    r = "benchmarks/results/"

    def closed() -> Any:
        return load(RESULTS / "closed_loop.json")["rows"]

    return [
        Snippet("closed_loop.md", (r + "closed_loop.json",), lambda: B.closed_loop_table(closed())),
        Snippet("closed_loop_all.md", (r + "closed_loop.json",), lambda: B.closed_loop_all_table(closed())),
        Snippet("ablations.md", (r + "closed_loop.json",), lambda: B.ablation_table(closed())),
        Snippet("robust_cbf.md", (r + "closed_loop.json", r + "closed_loop_robust_cbf.json"),
                lambda: B.robust_cbf_table(closed(), load(RESULTS / "closed_loop_robust_cbf.json")["rows"])),
        Snippet("modules.md", (r + "mpc.json", r + "safety.json"),
                lambda: B.modules_table(load(RESULTS / "mpc.json"), load(RESULTS / "safety.json"))),
        Snippet("certify_stages.md", (r + "safety.json",), lambda: B.certify_stages_table(load(RESULTS / "safety.json"))),
        Snippet("env.md", (r + "env_speed.json",), lambda: B.env_table(load(RESULTS / "env_speed.json"))),
        Snippet("env_speed.md", (r + "env_speed.json",), lambda: B.env_speed_table(load(RESULTS / "env_speed.json"))),
        Snippet("env_floor.md", (r + "env_speed.json",), lambda: B.env_floor_table(load(RESULTS / "env_speed.json"))),
        Snippet("env_speed_now.md", (r + ENV_SPEED_NOW,), lambda: B.env_speed_table(load(RESULTS / ENV_SPEED_NOW))),
        Snippet("broadphase.md", (r + "broadphase.json",),
                lambda: B.broadphase_table(load(RESULTS / "broadphase.json"))),
        Snippet("bare_motion.md", (r + "bare_motion.json",),
                lambda: B.bare_motion_table(load(RESULTS / "bare_motion.json"))),
        Snippet("train_speed.md", tuple(r + n for n in TRAIN_SPEED),
                lambda: B.train_speed_table([load(RESULTS / n) for n in TRAIN_SPEED])),
        Snippet("train_wall.md", tuple(r + n for n in TRAIN_WALL),
                lambda: B.train_wall_table([load(RESULTS / n) for n in TRAIN_WALL])),
        Snippet("eval_workers.md", (r + "eval_workers.json",),
                lambda: B.eval_workers_table(load(RESULTS / "eval_workers.json"))),
        Snippet("physics.md", (r + "physics.json",), lambda: B.physics_table(load(RESULTS / "physics.json"))),
        Snippet("planner.md", (r + "planner.json",), lambda: B.planner_table(load(RESULTS / "planner.json"))),
        Snippet("shield.md", (r + "shield.json",), lambda: B.shield_table(load(RESULTS / "shield.json"))),
        Snippet("old_timeouts.md", (r + "old_timeouts.json",),
                lambda: T.old_timeouts_table(load(RESULTS / "old_timeouts.json"))),
        Snippet("perturbation.md", (r + "perturbation.json",),
                lambda: T.perturbation_table(load(RESULTS / "perturbation.json"))),
        Snippet("reproducibility.md", tuple(r + n for n in REPRODUCIBILITY),
                lambda: T.reproducibility_table([load(RESULTS / n) for n in REPRODUCIBILITY])),
        Snippet("layers.md", ("tests/test_layers.py",),
                lambda: T.layers_table((ROOT / "tests" / "test_layers.py").read_text())),
    ]


README = ROOT / "README.md"
README_START = "<!-- results:start (generated by docs/gen_results.py from benchmarks/results; do not edit by hand) -->"
README_END = "<!-- results:end -->"


def readme_block() -> str:
    """The README's results section between its markers: one table of the robustness sweep and the seeds."""
    summary = load(RESULTS / "sweep_robustness" / "summary.json")
    seeds = [load(RESULTS / f"ppo_seeds_{cfg}.json") for cfg in SEED_CONFIGS]
    return T._join(
        "The robustness sweep: 1000 random halls per policy at nominal and at randomized physics (pose noise, "
        "latency, wheel slip, mass), every figure the plant's true state "
        "([robustness](docs/robustness.md)); and each PPO config trained on independent seeds, evaluated on 100 "
        "held-out halls no seed trained or was tuned on "
        "([training PPO](docs/training-ppo.md#five-independent-seeds-of-each-config); `ppo` trains without the "
        "shield and is not in the sweep). The sweep's PPO rows are the shipped runs of `agents/pretrained/`, seed 0 "
        "of each config's five seeds. "
        "The paper's three "
        "scenarios, ablations and timings: [benchmarks](docs/benchmarks.md).",
        T.readme_headline(summary, T.sweep_policy_order(), seeds),
        "PPO's action is a correction on a pure-pursuit tracker's command (`action.mode: residual` in each "
        "config), and the tracker alone (a zero action) already reaches every held-out hall: the success above "
        "is mostly the tracker's and the shield's. What PPO adds, on the "
        "same 100 held-out halls in each config's training world "
        "([training PPO](docs/training-ppo.md#five-independent-seeds-of-each-config)):",
        P.ppo_vs_tracker_table(seeds),
        T.machine_line(seeds[0]).replace(T.MACHINE_PREFIX, "The seed study's machine (from the JSON): ")
        + " When and how the sweep's rows ran: [robustness](docs/robustness.md#the-robustness-table).")


def readme_text(readme: Path = README) -> str:
    """``readme`` with its results block regenerated; a missing marker is an error naming it."""
    text = readme.read_text()
    if README_START not in text or README_END not in text:
        raise ValueError(f"{T._show(readme)} lacks the markers {README_START!r} ... {README_END!r}")
    head, rest = text.split(README_START, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_START}\n{readme_block().rstrip()}\n{README_END}{tail}"


def render(snippet: Snippet) -> str:
    """The file's full text: a do-not-edit note naming its sources, then the tables."""
    sources = ", ".join(snippet.sources)
    note = f"<!-- generated by docs/gen_results.py from {sources}: do not edit, rerun the script -->"
    return f"{note}\n\n{snippet.build().rstrip()}\n"


def stale(out: Path = OUT, readme: Path = README) -> list[str]:
    """A message per generated file in ``out`` (and ``readme``'s block) that is missing or differs from its sources."""
    problems = []
    try:
        if readme.read_text() != readme_text(readme):
            problems.append(f"stale: the results block of {T._show(readme)} differs from what benchmarks/results give")
    except (OSError, KeyError, ValueError, TypeError) as err:
        problems.append(f"cannot build the results block of {T._show(readme)}: {err!r}")
    for snippet in snippets():
        path = out / snippet.name
        try:
            text = render(snippet)
        except (OSError, KeyError, ValueError, TypeError) as err:
            problems.append(f"cannot build {T._show(path)} from {', '.join(snippet.sources)}: {err!r}")
            continue
        if not path.is_file():
            problems.append(f"missing: {T._show(path)} (from {', '.join(snippet.sources)})")
        elif path.read_text() != text:
            problems.append(f"stale: {T._show(path)} differs from what {', '.join(snippet.sources)} give")
    known = {s.name for s in snippets()}
    problems += [f"unknown: {T._show(p)} is not generated by docs/gen_results.py"
                 for p in sorted(out.glob("*.md")) if p.name not in known]
    return problems


def write(out: Path = OUT, readme: Path = README) -> list[Path]:
    """Write every generated file and ``readme``'s results block; returns the ones that changed."""
    out.mkdir(parents=True, exist_ok=True)
    changed = []
    text = readme_text(readme)
    if readme.read_text() != text:
        readme.write_text(text)
        changed.append(readme)
    for snippet in snippets():
        path, text = out / snippet.name, render(snippet)
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
            changed.append(path)
    return changed


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python docs/gen_results.py", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a generated file is stale, write nothing")
    args = parser.parse_args(argv)
    if args.check:
        problems = stale()
        for message in problems:
            print(message, file=sys.stderr)
        if problems:
            print("run: python docs/gen_results.py", file=sys.stderr)
            return 1
        print(f"docs/results: {len(snippets())} files up to date")
        return 0
    changed = write()
    for path in changed:
        print(f"wrote {T._show(path)}")
    print(f"docs/results: {len(snippets())} files, {len(changed)} changed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
