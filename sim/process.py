"""The wired device simulators in a child process of their own (simulator mode).

:class:`ProcessBench` has the :class:`sim.bench.SimBench` API the station uses
(``start``/``stop``, ``place_part``, ``prepare_scanner``, ``inject_fault``,
``describe``, ``make_drivers`` …) but hosts the scanner and the PSD simulators
in one child process, which serves them on 127.0.0.1 over the same wires as
before (the scanner's TCP stream, Modbus TCP). So the daemon's event loop does
only the daemon's work: the render of a part, the noise drawn at every START
(12.6 M counts for a headlamp-size map) and the simulators' framing run in the
"device", as they would on hardware, and the daemon only pays for reading the
wire. The camera and the light-field generator, which share state with the
station's own render of the part (the camera has no wire to simulate), stay
in-process, as in :class:`SimBench`.

Design choices:

* A fresh interpreter (``python -m sim.process``), never a fork of a daemon with
  threads and sockets, and not ``multiprocessing``'s spawn either (it would
  re-run the parent's ``__main__``). The child inherits one end of a socket pair,
  wrapped as a ``multiprocessing.connection.Connection``; its first message is
  the bench's settings, then requests are ``(id, op, args, kwargs)``, answered in
  order with ``(id, ok, result)``. ``place_part`` (synchronous in the bench API)
  is validated in the parent first and then sent without waiting: the pipe keeps
  the order, so the next ``prepare_scanner`` sees the part.
* The child ends when asked (``stop``), when the pipe closes (the parent exited
  or was killed: the kernel closes its end), and when its parent process id
  changes (checked every 0.2 s), so a ``kill -9`` of the daemon leaves no
  orphan simulator listening on loopback. ``stop`` waits for it, then
  terminates and finally kills it if it does not end.
* Cancellation reaches the child (issue 14, "cancellation that cancels"). Every
  request runs in the child under a :mod:`pipeline.cancel` token of its own
  (bound around the request, so ``asyncio.to_thread`` carries it into the render
  thread, whose blocks check it about once a second). A ``cancel`` message —
  ``(0, "cancel", (rid,), {})``, read by the child's pipe reader out of the
  request order and never answered — sets the token of request ``rid``. The
  parent sends it when the job's token (the one :func:`pipeline.cancel.bound`
  put around the acquisition) is set while it waits (halt, stop, a timeout of
  the job), and whenever a request stops being awaited (``asyncio.wait_for``'s
  cancellation on an acquisition timeout, the station stopping); the late
  answer is then dropped. A cancelled request answers ``Cancelled``, raised in
  the parent as :class:`pipeline.cancel.Cancelled`, so the station ends the job
  exactly as for an in-process render. The scan itself is stopped over the wire
  by the drivers' ``stop`` (laser off), as on hardware.

  Why cooperative and not "kill and restart the child": the child's event loop
  never runs the heavy work itself (renders are in worker threads), so it reads
  the cancel at once, and the render already has the checks that bound an
  in-process cancellation to about a second. Killing the child would instead
  drop the simulators' state (placed part, armed faults, laser history), change
  their ports and force every driver through a reconnect — a recovery path
  with more to go wrong than the thing it recovers from. A request the child
  cannot interrupt still cannot wedge the station: the parent stops waiting at
  the job's timeout, and ``stop`` ends the child (terminate, then kill).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection
from types import SimpleNamespace
from typing import Any

from pipeline import cancel
from sim.bench import SimBench

__all__ = ["REMOTE_KINDS", "ProcessBench", "SimProcessError"]

log = logging.getLogger("sim.process")

#: Simulators hosted in the child process (they have a wire the drivers talk over).
REMOTE_KINDS = ("scanner", "psd")

#: The out-of-band request that sets the cancellation token of a request in flight.
_CANCEL_OP = "cancel"


class SimProcessError(RuntimeError):
    """The simulator process failed a request, or is gone."""


# ------------------------------------------------------------------ child side


def _child_main(fd: int, parent_pid: int) -> None:
    logging.basicConfig(level=logging.WARNING)
    conn = Connection(fd)
    try:
        kw = conn.recv()
        asyncio.run(_child_serve(conn, parent_pid, kw))
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    finally:
        with contextlib.suppress(Exception):
            conn.close()


def _render_summary(render: Any) -> dict[str, Any]:
    return {"angular": list(render.angular), "max_angle_deg": float(render.max_angle_deg),
            "shape": list(render.deflection_map.shape)}


async def _child_serve(conn: Any, parent_pid: int, kw: dict[str, Any]) -> None:
    loop = asyncio.get_running_loop()
    inbox: asyncio.Queue[Any] = asyncio.Queue()
    # One cancellation token per request received and not yet answered; a ``cancel``
    # message (handled here, out of the request order, never answered) sets its target's.
    tokens: dict[int, threading.Event] = {}

    def readable() -> None:
        try:
            while conn.poll():
                msg = conn.recv()
                if msg[1] == _CANCEL_OP:
                    token = tokens.get(int(msg[2][0]))
                    if token is not None:
                        token.set()
                    continue
                tokens[msg[0]] = threading.Event()
                inbox.put_nowait(msg)
        except (EOFError, OSError):  # the parent's end closed: it is gone
            inbox.put_nowait(None)
            loop.remove_reader(conn.fileno())

    async def watchdog() -> None:
        while os.getppid() == parent_pid:  # noqa: ASYNC110 - no event tells of a re-parent
            await asyncio.sleep(0.2)
        inbox.put_nowait(None)  # re-parented: the daemon died without closing the pipe

    bench = SimBench(**kw)
    await bench.start()
    loop.add_reader(conn.fileno(), readable)
    dog = loop.create_task(watchdog())
    conn.send((0, True, {"scanner_url": bench.scanner_url,
                         "psd_address": list(bench.psd_address) if bench.psd_address else None,
                         "pid": os.getpid()}))
    try:
        while True:
            msg = await inbox.get()
            if msg is None:
                return
            rid, op, args, kwargs = msg
            token = tokens.get(rid) or threading.Event()
            try:
                if token.is_set():  # cancelled while it waited in the inbox
                    raise cancel.Cancelled(f"simulator-process {op} cancelled")
                with cancel.bound(token):  # reaches the render's thread (to_thread copies it)
                    result = await _child_op(bench, op, args, kwargs)
                reply = (rid, True, result)
            except Exception as exc:  # answered to the parent, which raises it there
                kind = ("cancelled" if isinstance(exc, cancel.Cancelled)
                        else "value" if isinstance(exc, ValueError) else "error")
                reply = (rid, False, (kind, f"{exc}"))
            finally:
                tokens.pop(rid, None)
            try:
                conn.send(reply)
            except (OSError, EOFError):
                return
            if op == "stop":
                return
    finally:
        dog.cancel()
        with contextlib.suppress(Exception):
            loop.remove_reader(conn.fileno())
        await bench.stop()


async def _child_op(bench: SimBench, op: str, args: tuple, kwargs: dict) -> Any:
    if op == "place_part":
        bench.place_part(*args)
        return None
    if op == "prepare_scanner":
        return _render_summary(await bench.prepare_scanner(*args, **kwargs))
    if op == "inject_fault":
        return bench.inject_fault(*args, **kwargs)
    if op == "state":
        sim = bench.scanner_sim
        return {"laser_on": bool(sim.laser_on) if sim else None,
                "laser_events": list(sim.laser_events) if sim else [],
                "scans": sim.scan_count if sim else 0,
                "psd_loads": bench.psd_sim.loads if bench.psd_sim else 0}
    if op == "arm_random_scanner_faults":
        from sim.chaos import arm_random_scanner_faults

        arm_random_scanner_faults(bench.scanner_sim, **kwargs)
        return None
    if op == "set_scanner_noise":
        return bench.set_scanner_noise(**kwargs)
    if op == "set_psd_noise":
        if bench.psd_sim is not None:
            bench.psd_sim.noise_std = float(args[0])
        return None
    if op == "stop":
        return None
    raise ValueError(f"unknown simulator-process request {op!r}")


# ------------------------------------------------------------------ parent side


class ProcessBench(SimBench):
    """A :class:`SimBench` whose scanner and PSD simulators run in a child process.

    Parameters are those of :class:`SimBench`, plus ``start_timeout_s`` (how
    long the child may take to import and start serving) and ``call_timeout_s``
    (the longest request, a headlamp-size render included).
    """

    def __init__(self, *, start_timeout_s: float = 120.0, call_timeout_s: float = 900.0,
                 **bench: Any) -> None:
        super().__init__(**bench)
        if not start_timeout_s > 0 or not call_timeout_s > 0:
            raise ValueError("start_timeout_s and call_timeout_s must be > 0")
        self.remote_kinds = tuple(k for k in self.kinds if k in REMOTE_KINDS)
        self.start_timeout_s = start_timeout_s
        self.call_timeout_s = call_timeout_s
        self.child_pid: int | None = None
        self._proc: Any = None
        self._conn: Any = None
        self._rid = 0
        self._no_wait: set[int] = set()
        self._replies: dict[int, tuple[bool, Any]] = {}
        self._call_lock = asyncio.Lock()
        self._io = threading.RLock()  # one reader/writer of the pipe at a time

    # ------------------------------------------------------------------ plumbing
    def _take(self) -> None:
        """Read one waiting reply into ``_replies`` (caller holds ``_io``; data is there)."""
        try:
            rid, ok, result = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise SimProcessError(f"the simulator process is gone: {exc}") from exc
        if rid in self._no_wait:
            self._no_wait.discard(rid)
            if not ok and result[0] != "cancelled":
                log.warning("simulator process: request %d failed: %s", rid, result[1])
            return
        self._replies[rid] = (ok, result)

    async def _recv(self, timeout_s: float) -> Any:
        """The first message of a fresh child (its hello)."""
        await self._wait_readable(timeout_s)
        return self._conn.recv()

    async def _wait_readable(self, timeout_s: float, rid: int | None = None, *,
                             token: threading.Event | None = None) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        conn = self._conn
        while not conn.poll():
            if rid is not None and rid in self._replies:
                return  # a synchronous call read it for us
            if token is not None and token.is_set():
                return  # the caller sends the cancellation
            if self._proc is not None and self._proc.poll() is not None:
                raise SimProcessError(f"the simulator process (pid {self._proc.pid}) "
                                      f"exited with code {self._proc.returncode}")
            left = deadline - loop.time()
            if left <= 0:
                raise SimProcessError(f"the simulator process did not answer within "
                                      f"{timeout_s:g} s")
            fut = loop.create_future()
            loop.add_reader(conn.fileno(), lambda f=fut: f.done() or f.set_result(None))
            try:
                # Wake often enough to notice a dead child or a set token.
                await asyncio.wait_for(fut, min(left, 1.0 if token is None else 0.1))
            except TimeoutError:
                pass
            finally:
                loop.remove_reader(conn.fileno())

    def _send(self, op: str, args: tuple, kwargs: dict) -> int:
        if self._conn is None:
            raise SimProcessError("the simulator process is not running; start the bench")
        with self._io:
            self._rid += 1
            try:
                self._conn.send((self._rid, op, args, kwargs))
            except (OSError, EOFError) as exc:
                raise SimProcessError(f"the simulator process is gone: {exc}") from exc
            return self._rid

    @staticmethod
    def _result(ok: bool, result: Any) -> Any:
        if not ok:
            kind, text = result
            exc = {"value": ValueError, "cancelled": cancel.Cancelled}.get(kind, SimProcessError)
            raise exc(text)
        return result

    async def _call(self, op: str, *args: Any, timeout_s: float | None = None,
                    **kwargs: Any) -> Any:
        timeout = self.call_timeout_s if timeout_s is None else timeout_s
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        token = cancel.current()  # the job's, when a job's acquisition awaits this
        async with self._call_lock:
            rid = self._send(op, args, kwargs)
            cancel_sent = False
            try:
                while rid not in self._replies:
                    if token is not None and token.is_set() and not cancel_sent:
                        # Halted or stopping: the child's work stops at its next check
                        # and answers Cancelled, which is raised here.
                        cancel_sent = self._send_cancel(rid)
                    await self._wait_readable(max(0.0, deadline - loop.time()), rid,
                                              token=None if cancel_sent else token)
                    with self._io:
                        while rid not in self._replies and self._conn.poll():
                            self._take()
            except BaseException:
                # No longer awaited (a timeout's cancellation, the station stopping, the
                # child not answering): stop its work too, and drop the late answer.
                with self._io:
                    if self._replies.pop(rid, None) is None and self._conn is not None:
                        self._no_wait.add(rid)
                        if not cancel_sent:
                            self._send_cancel(rid)
                raise
            return self._result(*self._replies.pop(rid))

    def _send_cancel(self, rid: int) -> bool:
        """Tell the child to cancel request ``rid`` (never answered); False if it is gone."""
        if self._conn is None:
            return False
        with self._io:
            try:
                self._conn.send((0, _CANCEL_OP, (rid,), {}))
            except (OSError, EOFError):
                return False
        log.info("simulator process: request %d cancelled", rid)
        return True

    def _call_sync(self, op: str, *args: Any, timeout_s: float = 10.0, **kwargs: Any) -> Any:
        """A short request from synchronous code (any thread); blocks until answered."""
        rid = self._send(op, args, kwargs)
        with self._io:
            while rid not in self._replies:
                if not self._conn.poll(timeout_s):
                    raise SimProcessError(f"the simulator process did not answer {op} "
                                          f"within {timeout_s:g} s")
                self._take()
            return self._result(*self._replies.pop(rid))

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        if self.running:
            return
        kinds = self.kinds
        self.kinds = tuple(k for k in kinds if k not in self.remote_kinds)
        try:
            await super().start()  # the in-process ones: camera, lfg
        finally:
            self.kinds = kinds
        if self.remote_kinds:
            ours, theirs = socket.socketpair()
            kw = {"scenes_dir": self.scenes_dir.resolve() if self.scenes_dir else None,
                  "seed": self.seed, "devices": self.remote_kinds,
                  "scanner_transport": self.scanner_transport, "cache": self.cache}
            try:
                self._proc = await asyncio.to_thread(
                    subprocess.Popen,
                    [sys.executable, "-m", "sim.process", "--fd", str(theirs.fileno()),
                     "--parent", str(os.getpid())],
                    pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL)
            finally:
                theirs.close()
            self._conn = Connection(ours.detach())
            try:
                self._conn.send(kw)
                _rid, _ok, hello = await self._recv(self.start_timeout_s)
            except BaseException:
                await self._end_child()
                raise
            self.child_pid = hello["pid"]
            self.scanner_url = hello["scanner_url"]
            self.psd_address = tuple(hello["psd_address"]) if hello["psd_address"] else None
            if self.current_scene is not None:  # placed before start: tell the child
                with self._io:
                    self._no_wait.add(self._send("place_part", (self.current_scene,), {}))
        self.running = True

    async def _end_child(self) -> None:
        proc, self._proc = self._proc, None
        conn, self._conn = self._conn, None
        if conn is not None:
            conn.close()  # the child sees EOF and ends, if it has not already
        if proc is None:
            return
        for end, wait_s in ((None, 5.0), (proc.terminate, 2.0), (proc.kill, 2.0)):
            if end is not None:
                end()
            with contextlib.suppress(subprocess.TimeoutExpired):
                await asyncio.to_thread(proc.wait, wait_s)
            if proc.poll() is not None:
                return

    async def stop(self) -> None:
        if self._conn is not None:
            try:
                await self._call("stop", timeout_s=10.0)
            except (SimProcessError, OSError) as exc:
                log.warning("simulator process did not stop cleanly: %s", exc)
        await self._end_child()
        await super().stop()

    # ------------------------------------------------------------------ parts
    def place_part(self, scene: Any) -> dict[str, Any]:
        info = super().place_part(scene)  # validated here: a bad scene raises at once
        if self._conn is not None:
            with self._io:
                self._no_wait.add(self._send("place_part", (self.current_scene,), {}))
        return info

    async def prepare_scanner(self, lines: int, points: int, **setup: Any) -> Any:
        """Render (or load) the part in the simulator process; the summary comes back
        (``angular``, ``max_angle_deg``, ``shape``), not the render."""
        if self.current_scene is None:
            raise RuntimeError("no part placed on the bench; call place_part first")
        if "scanner" not in self.remote_kinds:
            return await super().prepare_scanner(lines, points, **setup)
        summary = await self._call("prepare_scanner", lines, points, **setup)
        full = self._setup_for(lines, points, setup)
        self.setup = {k: list(v) if isinstance(v, tuple) else v for k, v in full.items()}
        self.last_render = SimpleNamespace(**summary)
        return self.last_render

    # ------------------------------------------------------------------ faults, state
    def inject_fault(self, device: str, kind: str, **kwargs: Any) -> Any:
        if device not in self.remote_kinds:
            return super().inject_fault(device, kind, **kwargs)
        # Synchronous, as SimBench's: waits (briefly) for the child's answer.
        return self._call_sync("inject_fault", device, kind, **kwargs)

    def set_scanner_noise(self, **noise: float) -> dict[str, float]:
        if "scanner" not in self.remote_kinds:
            return super().set_scanner_noise(**noise)
        return self._call_sync("set_scanner_noise", **noise)

    async def inject_fault_async(self, device: str, kind: str, **kwargs: Any) -> Any:
        """Arm a fault on a simulator, wherever it runs."""
        if device not in self.remote_kinds:
            return super().inject_fault(device, kind, **kwargs)
        return await self._call("inject_fault", device, kind, **kwargs)

    def arm_random_scanner_faults(self, *, rate: float, kinds: tuple[str, ...],
                                  seed: int) -> None:
        """:func:`sim.chaos.arm_random_scanner_faults` on the child's scanner simulator."""
        if "scanner" not in self.remote_kinds:
            raise ValueError("no scanner simulator on this bench")
        self._call_sync("arm_random_scanner_faults", rate=rate, kinds=kinds, seed=seed)

    async def device_state(self) -> dict[str, Any]:
        """The child's scanner laser state and counters (tests, diagnostics)."""
        return await self._call("state")


def main(argv: list[str] | None = None) -> None:
    """Entry of the simulator process (``python -m sim.process --fd FD --parent PID``)."""
    parser = argparse.ArgumentParser(prog="python -m sim.process")
    parser.add_argument("--fd", type=int, required=True)
    parser.add_argument("--parent", type=int, required=True)
    args = parser.parse_args(argv)
    _child_main(args.fd, args.parent)


if __name__ == "__main__":
    main()
