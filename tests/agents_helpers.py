"""A training config small enough for the tests: the shipped one on a budget of a few thousand steps."""

from __future__ import annotations

from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def tiny_config(tmp_path: Path, shield: bool, base: str = "ppo_shielded.yaml") -> Path:
    """``configs/<base>`` as it ships (its residual action, the shield's correction observed, its world), on a
    budget of a few thousand steps on ``straight``."""
    data = yaml.safe_load((ROOT / "configs" / base).read_text())
    if data.get("env_config"):  # relative to the repository, not to where the tests run
        data["env_config"] = str(ROOT / data["env_config"])
    data.update(scenarios=["straight"], timesteps=1024, n_envs=2, checkpoint_every=512)
    data["shield"]["enabled"] = shield
    data["eval"].update(every_steps=512, episodes=2)
    data["ppo"].update(n_steps=256, batch_size=128, n_epochs=2)
    data["ppo"]["policy_kwargs"]["net_arch"] = [16, 16]
    path = tmp_path / f"tiny_{Path(base).stem}_{shield}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path
