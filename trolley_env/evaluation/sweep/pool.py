"""Run a sweep's episodes on Ray: one actor per CPU, each episode one actor task, retried once.

Why actors and not plain tasks: Ray sends a worker its next plain task only after the last one's result
is back at the driver, so every episode waited a driver round trip: 4.3 ms on the 2-core VM, timed with
a 100 ms busy loop as the episode (2.7% of a 160 ms episode of the smoke grid). An actor queues the next
call while it runs the current one (:data:`DEPTH` calls in flight per actor), which cut that gap to
1.0 ms; ``benchmarks/bench_sweep.py`` measures the whole path against a plain loop. The actor also
keeps its episodes' envs and policies between calls, as a worker process did.

Calls are spread over the actors: each one goes to the actor with the fewest calls in flight (the first
such actor), so a short sweep (a few episodes left for ``--resume``) runs on every actor, not on the first.

An episode's ``timeout_s`` clock starts when it starts running, as the driver sees it: when the reply of
the call before it on its actor is back (the actor runs its calls in order), or, for an actor's first call,
when the actor has started (its :meth:`EpisodeActor.ready` reply). Time spent queued behind another
episode, or waiting for a new actor's worker process and a free CPU, is on no clock.

Failures, each counted as one attempt (an episode gets two):

* the episode raises: its error is kept, the episode goes back to the head of the queue;
* the actor dies (a crash in native code), or the episode runs past ``timeout_s`` (the actor is killed,
  since a running actor call cannot be cancelled): a new actor takes its place. The actor's oldest
  unfinished call is charged (a call whose reply died with the actor counts as unfinished), and the calls
  queued behind it are sent again without being charged an attempt. A call whose reply is back is never
  charged a timeout, even if the driver has not read it yet.

After the second attempt the episode is recorded as failed with its error: never dropped.
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable
from typing import Any

#: Calls in flight per actor: the running one and the next.
DEPTH = 2
ATTEMPTS = 2  #: tries per episode (one retry)
WAIT_S = 1.0  #: longest the driver blocks on replies before it checks the clocks again (s)

EpisodeFn = Callable[..., dict[str, Any]]
#: ``record(cell, row, attempts, error)``: a finished episode, ``row`` None when it failed with ``error``.
Record = Callable[[dict[str, Any], "dict[str, Any] | None", int, str], None]
Args = Callable[[dict[str, Any]], tuple[Any, ...]]


class EpisodeActor:
    """The actor's class: runs ``episode_fn(policy, scenario, condition, seed)``, the row its result."""

    def __init__(self, episode_fn: EpisodeFn) -> None:
        self._episode_fn = episode_fn

    def ready(self) -> int:
        """The actor's process id; its reply says the actor is up and its next call starts now."""
        return os.getpid()

    def run(self, *args: Any) -> dict[str, Any]:
        return self._episode_fn(*args)


class _Slot:
    """One actor, its calls in flight (oldest, the running one, first) and the running call's clock."""

    def __init__(self, actor: Any, starting: Any) -> None:
        self.actor = actor
        self.calls: deque[tuple[Any, dict[str, Any], int]] = deque()  # (ref, cell, attempt)
        self.starting: Any = starting  # the new actor's ready() call until its reply is read, then None
        self.since = time.monotonic()  # when the oldest call started running (about); only with calls

    def head_running(self) -> bool:
        """Whether the oldest call runs (the actor has started): its clock is :attr:`since`."""
        return self.starting is None and bool(self.calls)


class EpisodePool:
    """``size`` episode actors on an initialised ``ray`` module; :meth:`run` a sweep's episodes on them.

    A context manager: the actors are killed on exit. One pool can run several sweeps (its actors keep their
    envs and policies warm between them: ``run_sweep(..., pool=pool)``).
    """

    def __init__(self, ray: Any, episode_fn: EpisodeFn, size: int) -> None:
        self._ray = ray
        self._cls = ray.remote(num_cpus=1, max_restarts=0)(EpisodeActor)
        self._episode_fn = episode_fn
        self._slots = [_Slot(*self._new_actor()) for _ in range(max(1, size))]

    def __enter__(self) -> EpisodePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Kill the actors (idempotent)."""
        for slot in self._slots:
            self._ray.kill(slot.actor, no_restart=True)
        self._slots = []

    def _new_actor(self) -> tuple[Any, Any]:
        """A new actor and its :meth:`EpisodeActor.ready` call (the first in its queue)."""
        actor = self._cls.remote(self._episode_fn)
        return actor, actor.ready.remote()

    def run(self, todo: list[dict[str, Any]], args: Args, record: Record, timeout_s: float) -> None:
        """Run every cell of ``todo`` (``args(cell)`` are its episode's arguments) and ``record`` each one.

        ``timeout_s``: one episode's wall-time limit from when it starts running (s; module docstring).
        """
        if not self._slots:
            raise RuntimeError("EpisodePool.run after close()")
        run = _Run(self._ray, self._slots, self._new_actor, todo, args, record, timeout_s)
        try:
            while run.busy():
                run.fill()
                run.collect()
                run.check_clocks()
        finally:  # an interrupted run leaves no call running: its actors start afresh
            for slot in self._slots:
                if slot.calls:
                    run.replace(slot)


class _Run:
    """The state of one :meth:`EpisodePool.run`: the queue, whose reply each ref is, and the retries."""

    def __init__(
        self,
        ray: Any,
        slots: list[_Slot],
        new_actor: Callable[[], tuple[Any, Any]],
        todo: list[dict[str, Any]],
        args: Args,
        record: Record,
        timeout_s: float,
    ) -> None:
        self._ray, self._slots, self._new_actor = ray, slots, new_actor
        self._args, self._record, self._timeout_s = args, record, timeout_s
        self._queue: deque[tuple[dict[str, Any], int]] = deque((cell, 1) for cell in todo)
        #: the slot of every ref in flight: calls, and the ready() calls of actors still starting
        self._owner: dict[Any, _Slot] = {s.starting: s for s in slots if s.starting is not None}

    def busy(self) -> bool:
        """Whether an episode is queued or in flight."""
        return bool(self._queue) or any(slot.calls for slot in self._slots)

    def fill(self) -> None:
        """Send queued episodes, each to the actor with the fewest calls in flight, up to :data:`DEPTH`."""
        for depth in range(1, DEPTH + 1):
            for slot in self._slots:
                if not self._queue:
                    return
                if len(slot.calls) < depth:
                    self._send(slot)

    def _send(self, slot: _Slot) -> None:
        cell, attempt = self._queue.popleft()
        if not slot.calls:  # an idle actor starts it at once (a starting one when ready() is back)
            slot.since = time.monotonic()
        ref = slot.actor.run.remote(*self._args(cell))
        slot.calls.append((ref, cell, attempt))
        self._owner[ref] = slot

    def collect(self) -> None:
        """Wait up to :data:`WAIT_S` for replies; handle every reply that is back."""
        refs = list(self._owner)
        if not refs:
            return
        ready, _ = self._ray.wait(refs, num_returns=1, timeout=WAIT_S)
        if ready:
            ready, _ = self._ray.wait(refs, num_returns=len(refs), timeout=0)
        for ref in ready:
            slot = self._owner.pop(ref, None)
            if slot is not None:  # else sent again already, with the dead actor it was queued on
                self._reply(slot, ref)

    def _reply(self, slot: _Slot, ref: Any) -> None:
        """Handle the reply ``ref`` of ``slot``'s actor; the actor's next call starts running now."""
        try:
            row = self._ray.get(ref)
        except self._ray.exceptions.RayActorError as err:
            self._charge(slot, _message(err))  # the call it was running (or would have run first)
            return
        except Exception as err:  # noqa: BLE001 (the episode's own error)
            if ref == slot.starting:  # not the episode's: the actor is unusable
                self._charge(slot, _message(err))
                return
            self._retry_or_fail(*_take(slot, ref), _message(err))
        else:
            if ref == slot.starting:
                slot.starting = None
            else:
                cell, attempt = _take(slot, ref)
                self._record(cell, row, attempt, "")
        slot.since = time.monotonic()

    def check_clocks(self) -> None:
        """Replace the actor of every episode running past ``timeout_s`` whose reply is not back."""
        now = time.monotonic()
        for slot in self._slots:
            if not slot.head_running() or now - slot.since <= self._timeout_s:
                continue
            done, _ = self._ray.wait([slot.calls[0][0]], num_returns=1, timeout=0)
            if not done:  # else it finished in time: read on the next round
                self._charge(slot, f"timeout: over {self._timeout_s:g} s")

    def _charge(self, slot: _Slot, error: str) -> None:
        """A new actor in ``slot``; its oldest call is charged an attempt with ``error``."""
        head = self.replace(slot)
        if head is not None:
            self._retry_or_fail(*head, error)

    def replace(self, slot: _Slot) -> tuple[dict[str, Any], int] | None:
        """A new actor in ``slot``; the calls queued behind the running one go back, uncharged.

        Returns the running (oldest) call's cell and attempt, for the caller to charge (None: no call).
        """
        self._ray.kill(slot.actor, no_restart=True)
        for ref in [ref for ref, _, _ in slot.calls] + [slot.starting]:
            self._owner.pop(ref, None)
        for _, cell, attempt in list(slot.calls)[:0:-1]:
            self._queue.appendleft((cell, attempt))
        head = (slot.calls[0][1], slot.calls[0][2]) if slot.calls else None
        slot.calls.clear()
        slot.actor, slot.starting = self._new_actor()
        self._owner[slot.starting] = slot
        return head

    def _retry_or_fail(self, cell: dict[str, Any], attempt: int, error: str) -> None:
        if attempt < ATTEMPTS:
            self._queue.appendleft((cell, attempt + 1))
        else:
            self._record(cell, None, attempt, error)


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
