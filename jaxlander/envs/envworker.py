"""Sub-envs stepped in a child process on a core of their own, handed over through shared memory.

On one core the serial halves (envs step, the device call learns and acts) evict each other's
caches; on two both stay warm. Each side spin-waits on a sequence number in shared memory, so this
is for one training process on 2+ cores (BENCHMARKS.md, "Speed and ceilings"). `EnvWorker` is a
`gym.vector.VectorEnv` of `make_vector_env`'s sub-envs, built in the child: results are bitwise
the in-process ones. `step` goes through shared memory; `reset`, `call`, attributes and the infos
of episode ends through a pipe. A child's exception is re-raised here as itself; a dead child is
an EnvWorkerError, and a step longer than `timeout` an EnvStepTimeout naming the stuck sub-env
(the child is then killed). A child whose parent died unlinks the shared memory and exits. The
child ignores the stop signals (a hang-up reaches the whole process group): its parent
checkpoints, then closes it. The hand-over relies on x86's ordered stores, so `supported()` is
False elsewhere."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import platform
import signal
import time
from multiprocessing import shared_memory

import gymnasium as gym
import numpy as np

from jaxlander.envs.vector import as_recipe, make_vector_env
from jaxlander.errors import EnvStepTimeout, EnvWorkerError

# Header slots (int64): request sequence, reply sequence, request kind, reply status, and the index
# of the sub-env the child is stepping (-1 between steps).
_REQ, _REP, _KIND, _STATUS, _CURRENT = range(5)
_STEP, _PIPE, _CLOSE = 1, 2, 3  # request kinds
_OK, _WITH_INFO, _ERROR = 0, 1, 2  # reply status: infos or an exception follow on the pipe
_HEADER = 8
_IDLE_SPIN_S = 0.05  # the child spins this long after a request before it polls with sleeps
_LIVENESS_EVERY = 1 << 15  # parent spins between checks that the child is still alive


def supported() -> bool:
    """True where the spin hand-over is safe and useful: x86-64 with at least two usable cores."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0
    return platform.machine().lower() in ("x86_64", "amd64") and cores >= 2


def _layout(num_envs: int, obs_shape, obs_dtype, action_dtype):
    """(name, shape, dtype) of each shared array, in order, and the total byte size."""
    fields = [
        ("header", (_HEADER,), np.int64),
        ("actions", (num_envs,), action_dtype),
        ("obs", (num_envs,) + tuple(obs_shape), obs_dtype),
        ("rewards", (num_envs,), np.float64),
        ("terminated", (num_envs,), np.bool_),
        ("truncated", (num_envs,), np.bool_),
    ]
    offsets, size = [], 0
    for name, shape, dtype in fields:
        size = -(-size // 64) * 64  # each array on its own cache line
        offsets.append((name, shape, np.dtype(dtype), size))
        size += int(np.prod(shape)) * np.dtype(dtype).itemsize
    return offsets, size


def _views(buf, layout):
    return {name: np.ndarray(shape, dtype, buffer=buf, offset=off) for name, shape, dtype, off in layout}


def _child(shm_name: str, layout, conn, env, num_envs: int, make_kwargs: dict, core, parent: int) -> None:
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # stop requests are the parent's: it closes us
        signal.signal(signum, signal.SIG_IGN)
    if core is not None:
        os.sched_setaffinity(0, {core})
    shm = shared_memory.SharedMemory(name=shm_name)
    try:
        try:
            envs = make_vector_env(env, num_envs, **make_kwargs)  # env: an EnvRecipe, its imports made here
        except Exception as exc:  # noqa: BLE001 - reported to the parent as it is
            conn.send(exc)
            return
        conn.send(None)
        views = _views(shm.buf, layout)
        _mark_sub_envs(envs, views["header"])
        try:
            orphaned = _serve(views, conn, envs, parent)
        finally:
            for env in envs.envs:  # drop the views they hold, or the buffer cannot close
                env.__dict__.pop("step", None)
            del views
    finally:
        shm.close()
    if orphaned:  # the parent was killed: nobody else is left to remove the segment
        with contextlib.suppress(FileNotFoundError):
            shm.unlink()


def _mark_sub_envs(envs, hdr) -> None:
    """Make each sub-env write its index into the header before it steps (SyncVectorEnv steps them
    in order, each with its autoreset), so the parent can name the one a step is stuck in."""
    for env in envs.envs:

        def step(action, _step=env.step, _index=env.env_index):
            hdr[_CURRENT] = _index
            return _step(action)

        env.step = step


def _serve(a: dict, conn, envs, parent: int) -> bool:
    """The child's loop: wait for a request, do it, reply. Spins while requests come often.
    Returns True if the parent died without closing it, False after a close request."""
    hdr = a["header"]
    seen, spins, idle, last = 0, 0, False, time.perf_counter()
    while True:
        while hdr[_REQ] == seen:
            spins += 1
            if idle or spins % 4096 == 0:  # idle: a syscall beside a 0.5 ms sleep costs nothing
                if os.getppid() != parent:  # the parent died without closing us
                    return True
                idle = time.perf_counter() - last > _IDLE_SPIN_S
            if idle:  # nothing for a while (a checkpoint, the evaluation): poll gently
                time.sleep(0.0005)
        seen = int(hdr[_REQ])
        kind = int(hdr[_KIND])
        status = _OK
        if kind == _STEP:
            try:
                obs, rew, term, trunc, info = envs.step(a["actions"].copy())
                a["obs"][...] = obs
                a["rewards"][...] = rew
                a["terminated"][...] = term
                a["truncated"][...] = trunc
                if info:
                    conn.send(info)
                    status = _WITH_INFO
            except Exception as exc:  # noqa: BLE001
                conn.send(exc)
                status = _ERROR
        elif kind == _PIPE:
            name, args, kwargs = conn.recv()
            try:
                conn.send(getattr(envs, name)(*args, **kwargs))
            except Exception as exc:  # noqa: BLE001
                conn.send(exc)
                status = _ERROR
        else:  # _CLOSE
            envs.close()
            hdr[_STATUS] = _OK
            hdr[_REP] = seen
            return False
        hdr[_CURRENT] = -1
        hdr[_STATUS] = status
        hdr[_REP] = seen  # written last: the results above are in place when this is seen
        idle, last = False, time.perf_counter()


class EnvWorker(gym.vector.VectorEnv):
    """`make_vector_env(env_id, num_envs)` running in a child process pinned to `core`; a step that
    takes longer than `timeout` seconds (None: no limit) is an EnvStepTimeout."""

    def __init__(self, env, num_envs: int, core: int | None = None, timeout: float | None = None, **make_kwargs):
        recipe = as_recipe(env)  # names and JSON only: the child rebuilds it, --env-import included
        env_id = recipe.env_id
        probe = make_vector_env(recipe, 1, **make_kwargs)  # spaces and metadata, in-process
        self.single_observation_space = probe.single_observation_space
        self.single_action_space = probe.single_action_space
        self.metadata = dict(probe.metadata)
        self.render_mode = probe.render_mode
        probe.close()
        self.num_envs = num_envs
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.spec = None
        self.closed = False
        self.env_id, self.timeout = env_id, timeout
        layout, size = _layout(
            num_envs,
            self.single_observation_space.shape,
            self.single_observation_space.dtype,
            self.single_action_space.dtype,
        )
        self._shm = shared_memory.SharedMemory(create=True, size=size)
        self._a = _views(self._shm.buf, layout)
        self._hdr = self._a["header"]
        self._hdr[:] = 0
        self._hdr[_CURRENT] = -1
        self._seq = 0
        self._in_flight = False
        ctx = mp.get_context("spawn")  # forking a process that runs JAX's threads can deadlock
        self._conn, child_conn = ctx.Pipe()
        self._process = ctx.Process(
            target=_child,
            daemon=True,
            name="jaxlander-env-worker",
            args=(self._shm.name, layout, child_conn, recipe, num_envs, make_kwargs, core, os.getpid()),
        )
        self._process.start()
        child_conn.close()
        try:
            ready = self._conn.recv()
        except EOFError:
            self._cleanup()
            raise EnvWorkerError(
                f"the env worker process exited while starting (code {self._process.exitcode}); "
                f'a script that trains must start it under `if __name__ == "__main__":`, '
                f"as multiprocessing's spawn requires"
            ) from None
        if isinstance(ready, Exception):
            self._cleanup()
            raise ready

    # ---- the hand-over --------------------------------------------------------------------------
    def _request(self, kind: int) -> int:
        self._send(kind)
        return self._wait(timed=False)  # a reset or a replay may take long: only steps are timed

    def _send(self, kind: int) -> None:
        if self._in_flight:
            raise EnvWorkerError("a step is still in flight: call step_wait first")
        self._seq += 1
        self._hdr[_KIND] = kind
        self._hdr[_REQ] = self._seq  # written last
        self._in_flight = True

    def _wait(self, timed: bool = True) -> int:
        spins, deadline = 0, None
        while self._hdr[_REP] != self._seq:
            spins += 1
            if spins % _LIVENESS_EVERY == 0:  # every few ms: no syscall or clock read per step
                if not self._process.is_alive():
                    self._in_flight = False
                    raise EnvWorkerError(f"the env worker process died (exit code {self._process.exitcode})")
                if timed and self.timeout is not None:
                    now = time.perf_counter()
                    if deadline is None:  # the clock starts at the first check, a few ms in
                        deadline = now + self.timeout
                    elif now > deadline:
                        self._time_out()
        self._in_flight = False
        return int(self._hdr[_STATUS])

    def _time_out(self):
        """Kill the stuck child, free the shared memory, raise EnvStepTimeout naming the sub-env."""
        current = int(self._hdr[_CURRENT])
        self._process.kill()
        self._in_flight = False
        self._cleanup()
        where = f"sub-env {current} ({self.env_id})" if current >= 0 else f"the env worker ({self.env_id})"
        raise EnvStepTimeout(
            f"{where} did not finish a step within {self.timeout:g} s (--env-step-timeout); its process was killed"
        )

    def _recv(self):
        try:
            return self._conn.recv()
        except EOFError:
            raise EnvWorkerError(f"the env worker process died (exit code {self._process.exitcode})") from None

    def _remote(self, name: str, *args, **kwargs):
        if self.closed:
            raise EnvWorkerError("the env worker is closed")
        if self._in_flight:
            raise EnvWorkerError("a step is still in flight: call step_wait first")
        self._conn.send((name, args, kwargs))
        status = self._request(_PIPE)
        result = self._recv()
        if status == _ERROR:
            raise result
        return result

    # ---- VectorEnv ------------------------------------------------------------------------------
    def step(self, actions):
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions) -> None:
        """Start a step and return at once: the host can do other work while the child steps."""
        self._a["actions"][...] = actions
        self._send(_STEP)

    def step_wait(self):
        """The results of the step `step_async` started."""
        a = self._a
        status = self._wait()
        info = self._recv() if status != _OK else {}
        if status == _ERROR:
            raise info
        return a["obs"].copy(), a["rewards"].copy(), a["terminated"].copy(), a["truncated"].copy(), info

    @property
    def in_flight(self) -> bool:
        """A step was started with `step_async` and not yet collected."""
        return self._in_flight

    def reset(self, *, seed=None, options=None):
        return self._remote("reset", seed=seed, options=options)

    def call(self, name: str, *args, **kwargs):
        return self._remote("call", name, *args, **kwargs)

    def get_attr(self, name: str):
        return self._remote("get_attr", name)

    def set_attr(self, name: str, values):
        return self._remote("set_attr", name, values)

    def close(self, **kwargs):
        """Close the sub-envs and stop the child (at once with terminate=True)."""
        if self.closed:
            return
        self.closed = True
        if not kwargs.get("terminate") and self._process.is_alive():
            try:
                if self._in_flight:  # collect it, so the child is waiting for the close request
                    self._wait()
                    if int(self._hdr[_STATUS]) != _OK:
                        self._recv()
                self._seq += 1
                self._hdr[_KIND] = _CLOSE
                self._hdr[_REQ] = self._seq
                self._process.join(timeout=5)
            except Exception:  # noqa: BLE001 - closing must not raise over the error being reported
                pass
        self._cleanup()

    def _cleanup(self):
        self.closed = True
        if self._process.is_alive():
            self._process.kill()  # it ignores SIGTERM: stop requests are its parent's
        self._process.join(timeout=5)
        self._conn.close()
        self._a = self._hdr = None
        self._shm.close()
        with contextlib.suppress(FileNotFoundError):
            self._shm.unlink()

    def __del__(self):
        if not getattr(self, "closed", True):
            self.close(terminate=True)
