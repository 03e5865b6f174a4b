"""Which of torch's results move when it picks another CPU's kernels: its random draws, the policy's forward
pass, a PPO update.

Each setting of ``ATEN_CPU_CAPABILITY`` (``native``: what torch picks here; ``default``, ``avx2``: what it
would pick on a CPU without AVX2, or without AVX-512) runs in its own process and computes, from fixed seeds:

* ``randn``: ``torch.manual_seed(0)``, then 1000 ``torch.randn`` draws (float32);
* ``normal_sample``: a ``Normal(0, 1)`` sample of shape ``(4, 4)``, as PPO draws its actions;
* ``policy_forward``: the shipped ``ppo_shielded`` policy's deterministic action on 1000 random observations;
* ``mlp_float32``: a 36-64-64-4 tanh MLP with weights and inputs made in numpy, on a batch of 1000;
* ``ppo_update``: one gradient step of the shipped policy's network on a fixed batch (weights after it).

Every result is hashed (SHA-1 of its bytes); a row says, per quantity, whether the setting's hash equals
``native``'s, and the largest absolute difference.

    python benchmarks/bench_torch_kernels.py [--json FILE]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from common import revision_tree, run_cli, run_stamp

from trolley_env.files import output_file, write_json

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {"native": None, "default": "default", "avx2": "avx2"}
POLICY = ROOT / "agents" / "pretrained" / "ppo_shielded"


def _probe() -> dict[str, list[float]]:
    """The quantities of the module docstring, computed in this process."""
    import torch

    from agents.policy import load

    torch.manual_seed(0)
    out = {"randn": torch.randn(1000)}
    torch.manual_seed(0)
    out["normal_sample"] = torch.distributions.Normal(torch.zeros(4, 4), torch.ones(4, 4)).sample()
    rng = np.random.default_rng(0)
    policy = load(str(POLICY))
    net = policy.model.policy
    obs = rng.standard_normal((1000, net.observation_space.shape[0])).astype(np.float32)
    with torch.no_grad():
        out["policy_forward"] = net._predict(torch.as_tensor(obs), deterministic=True)
        weights = [rng.standard_normal(shape) / np.sqrt(shape[0]) for shape in ((36, 64), (64, 64), (64, 4))]
        x = torch.as_tensor(rng.standard_normal((1000, 36)), dtype=torch.float32)
        for k, w in enumerate(weights):
            x = x @ torch.as_tensor(w, dtype=torch.float32)
            x = torch.tanh(x) if k < 2 else x
        out["mlp_float32"] = x
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-4)
    _, log_prob, _ = net.evaluate_actions(torch.as_tensor(obs[:64]), torch.as_tensor(np.clip(obs[:64, :4], -1, 1)))
    (-log_prob.mean()).backward()
    optimizer.step()
    out["ppo_update"] = torch.cat([p.detach().flatten() for p in net.parameters()])
    return {k: np.asarray(v, dtype=np.float64).ravel().tolist() for k, v in out.items()}


def _run(capability: str | None) -> dict[str, np.ndarray]:
    """:func:`_probe` in a child process with ``ATEN_CPU_CAPABILITY=capability`` (None: torch's own pick)."""
    env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
    if capability is not None:
        env["ATEN_CPU_CAPABILITY"] = capability
    done = subprocess.run([sys.executable, __file__, "--child"], env=env, capture_output=True, text=True,
                          check=True, cwd=ROOT)
    return {k: np.array(v) for k, v in json.loads(done.stdout).items()}


def _digest(values: np.ndarray) -> str:
    return hashlib.sha1(values.tobytes()).hexdigest()[:12]


def compare() -> list[dict[str, Any]]:
    """One row per setting and quantity: its hash, whether it equals ``native``'s, the largest difference."""
    results = {name: _run(cap) for name, cap in SETTINGS.items()}
    rows = []
    for name, values in results.items():
        for quantity, v in values.items():
            ref = results["native"][quantity]
            rows.append({"setting": name, "quantity": quantity, "sha1": _digest(v),
                         "same_as_native": bool(np.array_equal(v, ref)),
                         "max_abs_diff": float(np.max(np.abs(v - ref)))})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=output_file, help="write the rows here")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(_probe()))
        return
    rows = compare()
    print("| setting | quantity | same as native | largest difference |\n|---|---|---|---|")
    for r in rows:
        same = "yes" if r["same_as_native"] else "no"
        print(f"| {r['setting']} | {r['quantity']} | {same} | {r['max_abs_diff']:.3g} |")
    if args.json:
        result = {**run_stamp(), "tree": revision_tree("WORKTREE")[1], "torch": _torch_version(), "rows": rows}
        write_json(args.json, json.dumps(result, indent=2) + "\n")


def _torch_version() -> str:
    import torch

    return str(torch.__version__)


if __name__ == "__main__":
    run_cli(main)
