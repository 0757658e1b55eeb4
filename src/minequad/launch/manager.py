"""LaunchManager: starts, stops and watches the robot's subsystems (paper Sec. II-B).

Each subsystem is a process in its own process group (and session), so a stop reaches everything
it spawned: SIGTERM to the group, SIGKILL after ``stop_timeout_s``. A waiter thread per process
reports its exit at once; the monitor thread then applies the restart policy (``always``,
``on-failure``, ``never``) with exponential backoff, runs the readiness/health checks (a TCP port
accepting, a fresh heartbeat file) and restarts a subsystem unhealthy too long. Output (stdout and
stderr) goes line by line to ``<log_dir>/<name>.log`` and the last lines stay in memory for status.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from minequad.launch.config import LaunchConfig, Subsystem

log = logging.getLogger(__name__)

# States a subsystem can be in.
STOPPED, STARTING, RUNNING, UNHEALTHY, STOPPING, BACKOFF, EXITED, FAILED = (
    "stopped",
    "starting",
    "running",
    "unhealthy",
    "stopping",
    "backoff",
    "exited",
    "failed",
)


@dataclass
class _Proc:
    spec: Subsystem
    log_path: Path
    tail: deque
    state: str = STOPPED
    wanted: bool = False
    popen: subprocess.Popen | None = None
    started_at: float | None = None  # monotonic
    started_wall: float | None = None
    since: float = field(default_factory=time.monotonic)
    exit_code: int | None = None
    restarts: int = 0
    in_row: int = 0  # consecutive restarts without a good run
    next_start: float | None = None
    ready: bool = False
    bad_since: float | None = None
    last_error: str = ""
    last_exit: str = ""  # how the previous run ended (kept across restarts)
    generation: int = 0  # which spawn the waiter/reader threads belong to


def _resolve(argv0: str) -> str:
    """A bare program name is looked up in this interpreter's bin (the venv) first, then PATH."""
    if argv0 == "{python}":
        return sys.executable
    if os.sep in argv0:
        return argv0
    path = os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "")])
    return shutil.which(argv0, path=path) or argv0


def _kill_group(pgid: int, sig: int) -> bool:
    try:
        os.killpg(pgid, sig)
        return True
    except (ProcessLookupError, PermissionError):
        return False


def _group_alive(pgid: int) -> bool:
    return _kill_group(pgid, 0)


class LaunchManager:
    def __init__(self, cfg: LaunchConfig, base_dir: str | Path | None = None) -> None:
        self.cfg = cfg
        self.base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
        self.log_dir = self._path(cfg.log_dir.replace("{robot}", cfg.robot))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._procs = {
            s.name: _Proc(s, self.log_dir / f"{s.name}.log", deque(maxlen=cfg.log_lines))
            for s in cfg.subsystems
        }
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._closing = False
        self.events: deque[tuple[float, str, str]] = deque(maxlen=500)
        self._monitor = threading.Thread(target=self._run, name="launch-monitor", daemon=True)
        self._monitor.start()

    def _path(self, p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else self.base_dir / q

    def _event(self, name: str, what: str) -> None:
        self.events.append((time.time(), name, what))
        log.info("launch: %s: %s", name, what)

    # ------------------------------------------------------------------ public
    def names(self) -> list[str]:
        return list(self._procs)

    def start_all(self) -> None:
        for name, p in self._procs.items():
            if p.spec.autostart:
                self.start(name)

    def start(self, name: str) -> dict:
        with self._cond:
            p = self._get(name)
            p.wanted, p.in_row, p.next_start = True, 0, None
            if not self._alive(p):
                self._spawn(p)
            self._cond.notify_all()
            return self._status(p)

    def stop(self, name: str) -> dict:
        """SIGTERM the subsystem's process group, SIGKILL after its stop timeout; returns when it is gone."""
        with self._cond:
            p = self._get(name)
            p.wanted, p.next_start = False, None
            popen = p.popen
            if popen is None:
                self._set(p, STOPPED)
                return self._status(p)
            self._set(p, STOPPING)
        self._terminate(p.spec, popen)
        with self._cond:
            if p.popen is popen:
                p.popen = None
                p.exit_code = popen.returncode
            self._set(p, STOPPED)
            self._event(name, f"stopped (exit {popen.returncode})")
            return self._status(p)

    def restart(self, name: str) -> dict:
        self.stop(name)
        with self._cond:
            self._get(name).restarts += 1
        return self.start(name)

    def status(self, name: str | None = None, lines: int = 10) -> list[dict] | dict:
        with self._cond:
            if name is not None:
                return self._status(self._get(name), lines)
            return [self._status(p, lines) for p in self._procs.values()]

    def wait_for(self, name: str, cond, timeout: float) -> dict:
        """Block until ``cond(status)`` holds (True) for ``name`` or ``timeout`` passes (TimeoutError)."""
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                st = self._status(self._get(name))
                if cond(st):
                    return st
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{name}: condition not met in {timeout:g} s (state {st['state']})")
                self._cond.wait(min(left, 0.1))

    def close(self) -> None:
        """Stop every subsystem (SIGTERM all at once, then SIGKILL the stragglers) and the monitor."""
        with self._cond:
            self._closing = True
            victims = []
            for p in self._procs.values():
                p.wanted, p.next_start = False, None
                if p.popen is not None:
                    victims.append((p, p.popen))
                    self._set(p, STOPPING)
            self._cond.notify_all()
        threads = [threading.Thread(target=self._terminate, args=(p.spec, po)) for p, po in victims]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        with self._cond:
            for p, po in victims:
                p.popen, p.exit_code = None, po.returncode
                self._set(p, STOPPED)
            self._cond.notify_all()
        self._monitor.join(timeout=5)

    def __enter__(self) -> LaunchManager:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals (hold the lock)
    def _get(self, name: str) -> _Proc:
        try:
            return self._procs[name]
        except KeyError:
            raise KeyError(
                f"unknown subsystem {name!r} (known: {', '.join(self._procs) or 'none'})"
            ) from None

    def _set(self, p: _Proc, state: str) -> None:
        if p.state != state:
            p.state, p.since = state, time.monotonic()
            self._cond.notify_all()

    @staticmethod
    def _alive(p: _Proc) -> bool:
        return p.popen is not None and p.popen.poll() is None

    def _status(self, p: _Proc, lines: int = 10) -> dict:
        now = time.monotonic()
        up = p.started_at is not None and p.state in (STARTING, RUNNING, UNHEALTHY)
        return {
            "name": p.spec.name,
            "state": p.state,
            "pid": p.popen.pid if p.popen is not None else None,
            "exit_code": p.exit_code,
            "restarts": p.restarts,
            "uptime_s": round(now - p.started_at, 3) if up else 0.0,
            "in_state_s": round(now - p.since, 3),
            "ready": p.ready,
            "restart": p.spec.restart,
            "next_start_in_s": None if p.next_start is None else round(max(0.0, p.next_start - now), 3),
            "last_error": p.last_error,
            "last_exit": p.last_exit,
            "command": " ".join(p.spec.command),
            "log": str(p.log_path),
            "tail": list(p.tail)[-lines:] if lines else [],
        }

    def _argv(self, s: Subsystem) -> list[str]:
        argv = [a.replace("{robot}", self.cfg.robot) for a in s.command]
        argv[0] = _resolve(argv[0])
        return argv

    def _spawn(self, p: _Proc) -> None:
        s = p.spec
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "MINEQUAD_ROBOT": self.cfg.robot}
        env.update({k: v.replace("{robot}", self.cfg.robot) for k, v in s.env.items()})
        cwd = self._path(s.cwd.replace("{robot}", self.cfg.robot)) if s.cwd else self.base_dir
        argv = self._argv(s)
        p.generation += 1
        p.ready, p.bad_since, p.exit_code = False, None, None
        self._rotate(p)
        try:
            popen = subprocess.Popen(
                argv,
                cwd=cwd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        except OSError as e:
            p.popen, p.last_error = None, f"cannot start {argv[0]}: {e.strerror or e}"
            self._append(p, f"=== {p.last_error}")
            self._event(s.name, p.last_error)
            self._after_exit(p, None)
            return
        p.popen, p.started_at, p.started_wall = popen, time.monotonic(), time.time()
        p.last_error = ""
        self._append(p, f"=== started pid {popen.pid}: {' '.join(argv)}")
        self._event(s.name, f"started pid {popen.pid}")
        self._set(p, STARTING)
        gen = p.generation
        threading.Thread(target=self._read, args=(p, popen), name=f"launch-log-{s.name}", daemon=True).start()
        threading.Thread(
            target=self._wait, args=(p, popen, gen), name=f"launch-wait-{s.name}", daemon=True
        ).start()
        if not (p.spec.check.tcp_port or p.spec.check.heartbeat_file):
            self._check(p, time.monotonic(), True)

    def _rotate(self, p: _Proc) -> None:
        try:
            if p.log_path.stat().st_size > self.cfg.log_max_bytes:
                p.log_path.replace(p.log_path.with_suffix(".log.1"))
        except FileNotFoundError:
            pass

    def _append(self, p: _Proc, line: str) -> None:
        p.tail.append(line)
        with open(p.log_path, "a", encoding="utf-8") as f:
            f.write(line + "\n")

    def _read(self, p: _Proc, popen: subprocess.Popen) -> None:
        with open(p.log_path, "a", encoding="utf-8", buffering=1) as f:
            for raw in popen.stdout:
                line = raw.decode("utf-8", "replace").rstrip("\n")
                f.write(line + "\n")
                with self._cond:  # status() copies the tail under the lock; wait_for() may want a line
                    p.tail.append(line)
                    self._cond.notify_all()
        popen.stdout.close()

    def _wait(self, p: _Proc, popen: subprocess.Popen, gen: int) -> None:
        code = popen.wait()
        _kill_group(popen.pid, signal.SIGKILL)  # the leader is gone: leave none of its children behind
        with self._cond:
            if p.popen is not popen or p.generation != gen or p.state == STOPPING:
                return  # stop() owns this exit
            p.popen, p.exit_code = None, code
            why = f"exited with code {code}" if code >= 0 else f"killed by {signal.Signals(-code).name}"
            p.last_error = p.last_exit = why
            self._append(p, f"=== {why}")
            self._event(p.spec.name, why)
            self._after_exit(p, code)

    def _after_exit(self, p: _Proc, code: int | None) -> None:
        s, now = p.spec, time.monotonic()
        failed = code != 0
        again = (
            p.wanted
            and not self._closing
            and (s.restart == "always" or (s.restart == "on-failure" and failed))
        )
        if not again:
            p.wanted = False
            self._set(p, FAILED if failed else EXITED)
            return
        if p.started_at is not None and code is not None and now - p.started_at >= s.backoff.reset_after_s:
            p.in_row = 0
        if s.max_restarts is not None and p.in_row >= s.max_restarts:
            p.wanted = False
            p.last_error += f"; gave up after {p.in_row} restarts"
            self._set(p, FAILED)
            return
        b = s.backoff
        delay = min(b.max_s, b.initial_s * b.factor**p.in_row)
        p.in_row += 1
        p.next_start = now + delay
        self._set(p, BACKOFF)

    def _terminate(self, s: Subsystem, popen: subprocess.Popen) -> None:
        pgid = popen.pid
        _kill_group(pgid, signal.SIGTERM)
        try:
            popen.wait(timeout=s.stop_timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("launch: %s ignored SIGTERM for %g s: SIGKILL", s.name, s.stop_timeout_s)
            self._event(s.name, f"SIGKILL after {s.stop_timeout_s:g} s")
            _kill_group(pgid, signal.SIGKILL)
            popen.wait()
        # The leader may have left children that ignore SIGTERM: the group goes with it.
        end = time.monotonic() + s.stop_timeout_s
        while _group_alive(pgid) and time.monotonic() < end:
            time.sleep(0.01)
        _kill_group(pgid, signal.SIGKILL)

    def _probe(self, p: _Proc) -> bool:
        """The readiness/health check of a live subsystem (no lock held: a connect may take 0.2 s)."""
        c = p.spec.check
        if c.tcp_port is not None:
            try:
                with socket.create_connection((c.tcp_host, c.tcp_port), timeout=0.2):
                    pass
            except OSError:
                return False
        if c.heartbeat_file is not None:
            hb = self._path(c.heartbeat_file.replace("{robot}", self.cfg.robot))
            try:
                mtime = hb.stat().st_mtime
            except FileNotFoundError:
                return False
            return mtime >= (p.started_wall or 0) - 1e-3 and time.time() - mtime <= c.heartbeat_max_age_s
        return True

    def _check(self, p: _Proc, now: float, ok: bool) -> None:
        """Apply a check's result: ready/running, or unhealthy (and restart when too long)."""
        c = p.spec.check
        if ok:
            if not p.ready:
                self._event(p.spec.name, "ready")
            p.ready, p.bad_since = True, None
            self._set(p, RUNNING)
            return
        if p.state == STARTING and p.started_at is not None and now - p.started_at < c.ready_timeout_s:
            return
        if p.bad_since is None:
            p.bad_since = now
            p.last_error = "not ready in time" if not p.ready else "health check failing"
            self._event(p.spec.name, p.last_error)
        self._set(p, UNHEALTHY)
        if c.restart_after_s is not None and now - p.bad_since >= c.restart_after_s:
            self._event(p.spec.name, f"unhealthy for {c.restart_after_s:g} s: restarting")
            popen = p.popen
            self._set(p, STOPPING)
            threading.Thread(target=self._kill_unhealthy, args=(p, popen), daemon=True).start()

    def _kill_unhealthy(self, p: _Proc, popen: subprocess.Popen) -> None:
        self._terminate(p.spec, popen)
        with self._cond:
            if p.popen is popen:
                p.popen, p.exit_code = None, popen.returncode
                p.last_error = "restarted: unhealthy"
                self._after_exit(p, popen.returncode if popen.returncode else 1)

    def _run(self) -> None:
        period = 1.0 / self.cfg.poll_hz
        while True:
            with self._cond:
                if self._closing:
                    return
                now = time.monotonic()
                for p in self._procs.values():
                    if p.state == BACKOFF and p.wanted and p.next_start is not None and now >= p.next_start:
                        p.next_start = None
                        p.restarts += 1
                        self._spawn(p)
                live = [
                    (p, p.generation)
                    for p in self._procs.values()
                    if p.state in (STARTING, RUNNING, UNHEALTHY) and self._alive(p)
                ]
            results = [(p, gen, self._probe(p)) for p, gen in live]
            with self._cond:
                now = time.monotonic()
                for p, gen, ok in results:
                    if p.generation == gen and p.state in (STARTING, RUNNING, UNHEALTHY) and self._alive(p):
                        self._check(p, now, ok)
                due = [p.next_start - now for p in self._procs.values() if p.next_start is not None]
                if not self._closing:
                    self._cond.wait(max(0.0, min([period, *due])))
