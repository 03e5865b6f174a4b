"""The tables ``bench_env.py`` prints: the machine and the two trees, the env's rates, the shield's cost."""

from __future__ import annotations

from typing import Any

from common import fmt_ci


def print_tables(rows: list[dict[str, Any]], trees: dict[str, dict[str, Any]], stamp: dict[str, Any]) -> None:
    """The machine, the date, the two trees, then the env table and the shield table."""
    m = stamp["machine"]
    print(f"{stamp['date']}  {m['cpu']}, {m['cores']} CPUs, Python {m['python']}, {m['platform']}")
    for tag in ("old", "new"):
        t = trees[tag]
        extra = f" + {t['modified_files']} modified files" if t["modified_files"] else ""
        changed = "" if t["digest_at_end"] == t["digest"] else f", edited during the run: {t['digest_at_end']}"
        print(f"  {tag}: {t['rev']} = {t['commit'][:10]}{extra} (sources {t['digest']}{changed}), {t['root']}")
        print(f"       worker RSS {t['rss_mb']:.0f} MB (one env per scenario)")
    print_env_table(rows)
    print_shield_table(rows[:-1])
    differing = [r["scenario"] for r in rows[:-1] if r["same_episodes_share"] < 1]
    if differing:
        print(f"\nnote: episode lengths differ between the trees on {', '.join(differing)} (rates still compare)")


def print_head(legend: str, head: str) -> None:
    """A table's legend after a blank line, its column heads and a rule as wide as they are."""
    print("\n" + legend)
    print(head + "\n" + "-" * len(head))


def print_env_table(rows: list[dict[str, Any]]) -> None:
    """Env steps/s per tree, the paired ratio new/old (wall and CPU time), the env against PyBullet's physics."""
    print_head(
        "env.step steps/s (medians over paired rounds); new/old: median [bootstrap 95% CI] of the paired ratios;"
        "\nbare/env: bare stepSimulation rate (world at rest) over the env's physics rate (env steps/s x substeps);"
        "\nglide/env: the same with the world's base joint gliding (bench_env.GLIDE m/s);"
        "\nenv/PyBullet: env.step time over the stepSimulation time inside it (the same episodes' physics);"
        "\nbare(old)/env new: the old tree's world at rest (PyBullet's default broadphase) over the new env's rate;"
        "\nbare/loop: bare/env's floor, the at-rest rate over the rate of the compiled physics loop alone",
        f"{'scenario':<19}{'old st/s':>9}{'new st/s':>9}  {'new/old wall':<20}{'new/old CPU':<20}"
        f"{'bare/env old':>12}  {'bare/env new':<20}{'bare(old)/env new':<20}"
        f"{'glide/env old':>13}  {'glide/env new':<20}"
        f"{'env/PyB old':>11}  {'env/PyB new':<20}{'bare/loop new':<20}{'reset ms o/n':>12}",
    )
    for r in rows:
        line = f"{r['scenario']:<19}{r['old_steps_per_s']:>9.0f}{r['new_steps_per_s']:>9.0f}  "
        line += f"{fmt_ci(r['ratio']):<20}{fmt_ci(r['ratio_cpu']):<20}"
        if r["scenario"] != "all":
            line += f"{r['old_bare_over_env'][0]:>12.2f}  {fmt_ci(r['new_bare_over_env']):<20}"
            line += f"{fmt_ci(r['new_bare_old_world_over_env']) if 'new_bare_old_world_over_env' in r else '-':<20}"
            line += f"{r['old_glide_over_env'][0]:>13.2f}  {fmt_ci(r['new_glide_over_env']):<20}"
            if "new_env_over_physics" in r:
                line += f"{r['old_env_over_physics'][0]:>11.2f}  {fmt_ci(r['new_env_over_physics']):<20}"
            else:
                line += f"{'-':>11}  {'-':<20}"
            line += f"{fmt_ci(r['new_bare_over_loop']) if 'new_bare_over_loop' in r else '-':<20}"
            line += f"{r['old_reset_ms']:>6.1f}/{r['new_reset_ms']:<5.1f}"
        print(line)


def print_shield_table(rows: list[dict[str, Any]]) -> None:
    """The shield's own cost per step (certify and the rest), shield.step over the env step inside it."""
    print_head(
        "SafetyShield.step on the same episodes: us = its own cost per step (step minus the env step inside),"
        "\ncertify = the filter alone; shield/env = SafetyShield.step time over the env step time inside it",
        f"{'scenario':<19}{'old us':>7}{'certify':>8}{'new us':>7}{'certify':>8}  "
        f"{'shield/env old':<15}{'shield/env new':<20}{'shielded steps/s new/old':<24}",
    )
    for r in rows:
        print(
            f"{r['scenario']:<19}{r['old_shield_us']:>7.0f}{r['old_certify_us']:>8.0f}{r['new_shield_us']:>7.0f}"
            f"{r['new_certify_us']:>8.0f}  {r['old_shield_over_env'][0]:<15.2f}{fmt_ci(r['new_shield_over_env']):<20}"
            f"{fmt_ci(r['shield_ratio']):<24}"
        )
