"""Run a sweep's episodes on Ray: one actor per CPU, each episode one actor task, retried once.

Why actors and not plain tasks: Ray sends a worker its next plain task only after the last one's result
is back at the driver, so every episode waited a driver round trip: 4.3 ms on the 2-core VM, timed with
a 100 ms busy loop as the episode (2.7% of a 160 ms episode of the smoke grid). An actor queues the next
call while it runs the current one (:data:`DEPTH` calls in flight per actor), which cut that gap to
1.0 ms; ``benchmarks/bench_sweep.py`` measures the whole path against a plain loop. The actor also
keeps its episodes' envs and policies between calls, as a worker process did.

Failures, each counted as one attempt (an episode gets two):

* the episode raises: its error is kept, the episode goes back to the head of the queue;
* the actor dies (a crash in native code), or the episode runs past ``timeout_s`` (the actor is killed,
  since a running actor call cannot be cancelled): a new actor takes its place. The actor's oldest
  unfinished call is charged (a call whose reply died with the actor counts as unfinished), and the calls
  queued behind it are sent again without being charged an attempt.

After the second attempt the episode is recorded as failed with its error: never dropped.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

#: Calls in flight per actor: the running one and the next.
DEPTH = 2
ATTEMPTS = 2  #: tries per episode (one retry)

EpisodeFn = Callable[..., dict[str, Any]]
#: ``record(cell, row, attempts, error)``: a finished episode, ``row`` None when it failed with ``error``.
Record = Callable[[dict[str, Any], "dict[str, Any] | None", int, str], None]


class EpisodeActor:
    """The actor's class: runs ``episode_fn(policy, scenario, condition, seed)``, the row its result."""

    def __init__(self, episode_fn: EpisodeFn) -> None:
        self._episode_fn = episode_fn

    def run(self, *args: Any) -> dict[str, Any]:
        return self._episode_fn(*args)


class _Slot:
    """One actor and the calls it has in flight, oldest (the running one) first."""

    def __init__(self, actor: Any) -> None:
        self.actor = actor
        self.calls: deque[tuple[Any, dict[str, Any], int]] = deque()  # (ref, cell, attempt)
        self.head_since = time.monotonic()  # when the oldest call started running (about)


class EpisodePool:
    """``size`` episode actors on an initialised ``ray`` module; :meth:`run` a sweep's episodes on them.

    A context manager: the actors are killed on exit. One pool can run several sweeps (its actors keep their
    envs and policies warm between them: ``run_sweep(..., pool=pool)``).
    """

    def __init__(self, ray: Any, episode_fn: EpisodeFn, size: int) -> None:
        self._ray = ray
        self._cls = ray.remote(num_cpus=1, max_restarts=0)(EpisodeActor)
        self._episode_fn = episode_fn
        self._slots = [_Slot(self._new_actor()) for _ in range(max(1, size))]

    def __enter__(self) -> EpisodePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Kill the actors (idempotent)."""
        for slot in self._slots:
            self._ray.kill(slot.actor, no_restart=True)
        self._slots = []

    def _new_actor(self) -> Any:
        return self._cls.remote(self._episode_fn)

    def run(
        self,
        todo: list[dict[str, Any]],
        args: Callable[[dict[str, Any]], tuple[Any, ...]],
        record: Record,
        timeout_s: float,
    ) -> None:
        """Run every cell of ``todo`` (``args(cell)`` are its episode's arguments) and ``record`` each one."""
        queue: deque[tuple[dict[str, Any], int]] = deque((cell, 1) for cell in todo)
        owner: dict[Any, _Slot] = {}

        def retry_or_fail(cell: dict[str, Any], attempt: int, error: str) -> None:
            if attempt < ATTEMPTS:
                queue.appendleft((cell, attempt + 1))
            else:
                record(cell, None, attempt, error)

        def replace(slot: _Slot) -> tuple[dict[str, Any], int]:
            """A new actor in ``slot``; the calls queued behind the running one go back, uncharged.

            Returns the running (oldest) call's cell and attempt, for the caller to charge.
            """
            self._ray.kill(slot.actor, no_restart=True)
            for ref, _, _ in slot.calls:
                owner.pop(ref, None)
            for _, cell, attempt in list(slot.calls)[:0:-1]:
                queue.appendleft((cell, attempt))
            _, cell, attempt = slot.calls[0]
            slot.calls.clear()
            slot.actor, slot.head_since = self._new_actor(), time.monotonic()
            return cell, attempt

        if not self._slots:
            raise RuntimeError("EpisodePool.run after close()")
        try:
            while queue or owner:
                for slot in self._slots:
                    while queue and len(slot.calls) < DEPTH:
                        cell, attempt = queue.popleft()
                        if not slot.calls:
                            slot.head_since = time.monotonic()
                        ref = slot.actor.run.remote(*args(cell))
                        slot.calls.append((ref, cell, attempt))
                        owner[ref] = slot
                ready, _ = self._ray.wait(list(owner), num_returns=1, timeout=1.0)
                for ref in ready:
                    slot = owner.pop(ref, None)
                    if slot is None:  # sent again already, with the dead actor it was queued on
                        continue
                    try:
                        row = self._ray.get(ref)
                    except self._ray.exceptions.RayActorError as err:
                        retry_or_fail(*replace(slot), _message(err))  # the call it was running: charged
                        continue
                    except Exception as err:  # noqa: BLE001 (the episode's own error)
                        cell, attempt = _take(slot, ref)
                        retry_or_fail(cell, attempt, _message(err))
                    else:
                        cell, attempt = _take(slot, ref)
                        record(cell, row, attempt, "")
                    slot.head_since = time.monotonic()
                now = time.monotonic()
                for slot in self._slots:
                    if slot.calls and now - slot.head_since > timeout_s:
                        retry_or_fail(*replace(slot), f"timeout: over {timeout_s:g} s")
        finally:  # an interrupted run leaves no call running: its actors start afresh
            for slot in self._slots:
                if slot.calls:
                    replace(slot)


def _take(slot: _Slot, ref: Any) -> tuple[dict[str, Any], int]:
    """Remove the finished call ``ref`` from ``slot`` (the oldest one, as an actor runs calls in order)."""
    for i, (r, cell, attempt) in enumerate(slot.calls):
        if r == ref:
            del slot.calls[i]
            return cell, attempt
    raise KeyError(ref)


def _message(err: BaseException) -> str:
    """The first line of an episode's error (the cause inside Ray's wrapper), at most 500 characters."""
    cause = getattr(err, "cause", None) or err
    return f"{type(cause).__name__}: {cause}".splitlines()[0][:500]
