"""Evaluate the reference policy (MPC -> DT-CLF -> CBF) on a scenario: the paper's metrics as JSON.

    python -m baselines.evaluate --scenario u_turn [--no-cbf | --centralized-cbf] [--robust-cbf] [--no-clf]
        [--trolleys N] [--seed K] [--episodes N] [--json FILE] [--plot DIR] [--video FILE.gif]
        [--controller FILE] [--env-config FILE] [--env TrolleyQueueReal-v0 [--link FILE]] [--record DIR]

Prints one JSON object (also written to ``--json FILE``) with the keys of DESIGN.md 5::

    success, termination, steps, sim_time_s, distance_error_cm{mean, std, max}, phi_max_deg[2],
    timing_ms{planner, mpc{median, p99}, clf{median, p99}, cbf{median, p99}}

``distance_error_cm`` is over ``|L - L_ref|`` measured after every control step (the paper's mean and
standard deviation of the absolute error); ``phi_max_deg`` is the largest ``|phi_i|`` per robot. A stage
that is switched off has ``null`` timings. Extra keys: ``scenario``, ``trolleys``, ``modules``,
``timing_ms.step`` (the whole control step; every stage timing also has ``max``; ``timing_ms.planner`` is one
number, the median over the episodes of the reset's planning time), ``fallbacks`` (event counts; ``counts``:
every event count the policy and the shield recorded), ``filter_residuals`` (the worst CLF/CBF residuals
after the filter, and the steps where each condition did not hold: the CBF may undo the CLF's correction),
``within_safe_band`` (``|phi_i| <= phi_max`` throughout), and the keys ``agents.evaluate`` documents:
``break_rate``, ``collision_rate``, ``time_to_goal_s{mean, max}`` (s, over the successful episodes),
``mean_return``, ``shield`` (a shield ran), ``shield_intervention_rate``, ``shield_cbf_rate`` (the share of
steps whose command the shield's CBF stage changed; both null without a shield). ``trolleys``, ``l_ref_m``
(m), ``seed`` and ``modules`` are the first episode's; ``scenario`` is the sorted list of the episodes'
scenario names when there are several.
With ``--episodes N > 1`` the top-level values pool all episodes (``success``: all succeeded;
``termination``: the first failure's, else ``goal_reached``; ``steps``, ``sim_time_s``: totals) and
``per_episode`` (a row per episode) is added; ``episodes``, ``success_rate`` and ``terminations`` are
always there. If an episode after the first fails (a reset that finds no plan, a lost link), the episodes
before it are still summarized and written, with ``aborted`` (``episode``: its 0-based index, ``episodes``,
``error``), and the CLI then prints the error and exits 2. ``--plot DIR`` writes the
figure panels as PNG (:mod:`trolley_env.evaluation.plots`). ``--video FILE.gif`` records the episode (the first one only
with ``--episodes N > 1``) as the env's ``render_mode="rgb_array"`` frames, one after reset and one per
control step, played at the env's ``render_fps``, and writes it as an animated GIF after the run
(:mod:`trolley_env.evaluation.video`); without it the env does not render. A progress bar over the
episodes (with ``--episodes N > 1``) and, at the end, a summary table go to stderr; stdout carries only the JSON.

``--record DIR`` writes the run as a rosbag2 bag (``DIR/metadata.yaml`` and one ``.mcap``; every episode,
in time order): both robots' ``cmd_vel`` and poses on the link's topics, the plan, the goal, the queue,
the filter's reports and the episodes' events (:mod:`trolley_env.evaluation.recording`).

``--env TrolleyQueueReal-v0`` runs the same policy on the real robots (or the emulator,
``python -m trolley_env.real.emulator``) over the link of ``--link FILE`` (default
``configs/real_robot.yaml``), with the same JSON; there each episode starts where the robots are, so an
episode after the first starts where the one before it ended (a reset with the robots still at the goal is
refused: drive them back first).

Bad input (an unknown scenario, a bad config, an unplannable scenario, a ``--json FILE`` that cannot be
written, a ``--video FILE`` that is not ``.gif`` or cannot be written, a ``--record DIR`` that exists and is
not empty or cannot be written: checked before anything runs) prints ``error: ...`` and exits 2;
so do bad arguments (``--no-cbf`` with ``--centralized-cbf``, ``--trolleys`` outside what a scenario
accepts), with the usage line.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import trolley_env  # noqa: F401  (registers TrolleyQueue-v0)
from baselines.policy import ControllerConfig, ReferencePolicy, load_controller_config
from trolley_env.config import ConfigError, EnvConfig, load_config
from trolley_env.evaluation import EpisodeLog, summarize
from trolley_env.evaluation import evaluate as evaluate_policy
from trolley_env.evaluation.outputs import Plan, add_output_args, run_cli
from trolley_env.evaluation.video import Recording
from trolley_env.factory import ENV_IDS, SIM_ID, LinkSource
from trolley_env.scenarios import MAX_QUEUE
from trolley_env.strict import non_negative_int, positive_int


__all__ = ["build_parser", "evaluate", "main", "stack_label", "summarize"]  # summarize: the metrics, re-exported


def evaluate(
    scenario: str,
    controller: ControllerConfig,
    env_config: EnvConfig,
    trolleys: int | None = None,
    seed: int = 0,
    episodes: int = 1,
    progress: bool = True,
    recording: Recording | None = None,
    env_id: str = SIM_ID,
    link: LinkSource = None,
    record: str | Path | None = None,
) -> list[EpisodeLog]:
    """Run ``episodes`` episodes of the reference policy on ``scenario`` and return their logs.

    Episode ``i`` resets with seed ``seed + i``. With ``recording``, the env renders (``rgb_array``) and the
    first episode's frames are kept in it (:func:`trolley_env.evaluation.evaluate`). ``trolleys`` overrides
    the scenario's queue length; ``link`` is the robot link of ``TrolleyQueueReal-v0``; ``record`` a bag
    directory for the run.
    """
    policy = ReferencePolicy(controller, env_config)
    return evaluate_policy(
        policy, [scenario], env_config, episodes, seed, env_id=env_id, link=link, trolleys=trolleys,
        recording=recording, progress=progress, record=record,
    )


def _trolley_count(text: str) -> int:
    """``--trolleys``: the queue lengths a scenario accepts (:data:`trolley_env.scenarios.MAX_QUEUE`)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 1 <= n <= MAX_QUEUE:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, {MAX_QUEUE}], got {n}")
    return n


def stack_label(controller: ControllerConfig) -> str:
    """The summary table's name of the stack: which CBF runs (and whether the DT-CLF does)."""
    safety = controller.safety
    cbf = f"{'robust ' if safety.cbf == 'robust' else ''}{safety.mode} CBF" if safety.enable_cbf else "no CBF"
    return f"reference stack ({cbf}{'' if safety.enable_clf else ', no DT-CLF'})"


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    parser = argparse.ArgumentParser(
        prog="python -m baselines.evaluate", description=__doc__.splitlines()[0] if __doc__ else None
    )
    parser.add_argument(
        "--scenario", required=True, help="built-in name (u_turn, u_turn_mirror, ...), YAML file or random"
    )
    cbf = parser.add_mutually_exclusive_group()  # the CBF mode means nothing with the CBF off
    cbf.add_argument("--no-cbf", action="store_true", help="switch the CBF stage off")
    cbf.add_argument("--centralized-cbf", action="store_true", help="the centralized CBF-QP (eq. 27)")
    parser.add_argument(
        "--robust-cbf", action="store_true", help="the robust CBF (trolley_env.safety: actuator lag and dead time)"
    )
    parser.add_argument("--no-clf", action="store_true", help="switch the DT-CLF stage off")
    parser.add_argument(
        "--trolleys", type=_trolley_count, help=f"number of trolleys, 1..{MAX_QUEUE} (default: the scenario's)"
    )
    parser.add_argument(
        "--seed", type=non_negative_int, default=0, help="reset seed of the first episode (episode i: seed + i)"
    )
    parser.add_argument("--episodes", type=positive_int, default=1, help="number of episodes")
    add_output_args(parser)
    parser.add_argument("--controller", metavar="FILE", help="controller YAML (default: configs/controller.yaml)")
    parser.add_argument("--env-config", metavar="FILE", help="environment YAML (default: the env defaults)")
    parser.add_argument("--env", default=SIM_ID, choices=ENV_IDS, help=f"environment id (default: {SIM_ID})")
    parser.add_argument(
        "--link", metavar="FILE", help="robot link YAML for TrolleyQueueReal-v0 (default: configs/real_robot.yaml)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input, or an episode after the first failed)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.robust_cbf and args.no_cbf:
        parser.error("--robust-cbf: not allowed with --no-cbf (the robust CBF is a CBF)")
    return run_cli(args, lambda: _plan(args))


def _plan(args: argparse.Namespace) -> Plan:
    """The run the arguments ask for: the env config, the controller with its modules, the link."""
    env_config = load_config(args.env_config)
    controller = load_controller_config(args.controller).with_modules(
        # a flag given changes its module; none given keeps the controller file's settings
        # (--centralized-cbf and --robust-cbf name a CBF: they switch it on)
        clf=False if args.no_clf else None,
        cbf=False if args.no_cbf else (True if args.centralized_cbf or args.robust_cbf else None),
        centralized=args.centralized_cbf or None, robust=args.robust_cbf or None,
    )
    if args.link is not None and args.env == SIM_ID:
        raise ConfigError(f"--link: only with --env TrolleyQueueReal-v0, not {SIM_ID}")
    link = args.link if args.env != SIM_ID else None
    return Plan(
        lambda outputs: evaluate(
            args.scenario, controller, env_config, args.trolleys, args.seed, args.episodes,
            recording=outputs.recording, env_id=args.env, link=link, record=outputs.record,
        ),
        stack_label(controller),
    )


if __name__ == "__main__":
    sys.exit(main())
