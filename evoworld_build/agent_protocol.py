"""The agent protocol: an agent is any program that speaks JSON lines on stdin/stdout.

Messages from the evaluator (one JSON object per line on the agent's stdin):

- ``{"type": "reset", "episode": {...public episode fields...}, "history": [...public
  observation rows...], "pose": [x, y, z, yaw], "actions": [...], "budgets": {...}}``
  starts an episode; the agent answers with an action.
- ``{"type": "observation", ...}`` (see :meth:`evoworld_build.env.HighLevelEnv.step`): the
  result of the last action; the agent answers with the next action.
- ``{"type": "end", "episode_id": ..., "reason": ...}``: the episode is over; no answer.
- ``{"type": "close"}``: the run is over; the agent should exit.

Actions (one JSON object per line on the agent's stdout):
``{"action": "NAVIGATE_TO" | "INSPECT", "state_id": "st_..."}``, ``{"action": "EXPLORE"}``,
``{"action": "STOP", "state_id": "st_..."}`` (``state_id`` optional: defaults to the last
inspected state) or ``{"action": "NOT_FOUND"}``. Any action may carry the agent's current
belief, ``"belief": {"st_...": p, ..., "unknown": p}`` over the candidate states (summing to
1); the evaluator scores these for calibration before navigation (the first action) and
after each update. Anything else on stdout is a protocol error; logs go to stderr.

The agent runs as a subprocess (:class:`AgentProcess`) in a working folder of its own with
a scrubbed environment (``PATH``, ``HOME`` = its folder, ``TMPDIR``, locale): it receives no
path to the build, the private tree or the evaluator's output. Each episode has a
wall-clock limit; an agent that exits, hangs, prints a non-JSON line or a line longer than
``max_line_bytes`` ends that episode as a failure with the reason logged, and is restarted
for the next episode.

:class:`Agent` is the Python base class: subclass it, implement :meth:`Agent.act`, and call
``MyAgent().run()`` in ``__main__``.
"""

from __future__ import annotations

import json
import os
import queue
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from .errors import UsageError, describe

_EOF = object()


class AgentFailure(Exception):
    """The agent broke the protocol, exited, or ran out of time (``reason`` says which)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def agent_argv(command: str | Sequence[str], *, base: Path | None = None) -> list[str]:
    """The agent command as argv (no shell). Arguments naming an existing relative file are
    made absolute against ``base`` (the caller's folder), since the agent runs elsewhere."""
    argv = shlex.split(command) if isinstance(command, str) else [str(a) for a in command]
    if not argv:
        msg = describe("empty agent command", field="--agent", expected='a command such as "python my_agent.py"',
                       found=command)
        raise UsageError(msg)
    base = base or Path.cwd()
    out = []
    for a in argv:
        p = Path(a)
        out.append(str((base / p).resolve()) if not p.is_absolute() and (base / p).is_file() else a)
    return out


def scrubbed_env(workdir: Path) -> dict[str, str]:
    """The agent's environment: nothing of the evaluator's but PATH and the locale."""
    tmp = workdir / "tmp"
    tmp.mkdir(parents=True, exist_ok=True)
    return {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(workdir), "TMPDIR": str(tmp),
            "LANG": "C.UTF-8", "LC_ALL": "C.UTF-8", "PYTHONUNBUFFERED": "1", "PYTHONDONTWRITEBYTECODE": "1"}


class AgentProcess:
    """One running agent program (restartable).

    Parameters
    ----------
    argv : the program and its arguments.
    workdir : the agent's own folder (created; its cwd and HOME; stderr goes to
        ``stderr.log`` there).
    max_line_bytes : longest accepted output line.
    """

    def __init__(self, argv: Sequence[str], workdir: Path, *, max_line_bytes: int) -> None:
        self.argv = list(argv)
        self.workdir = Path(workdir)
        self.max_line_bytes = int(max_line_bytes)
        self.proc: subprocess.Popen | None = None
        self.lines: queue.Queue = queue.Queue()
        self._stderr: IO[bytes] | None = None
        self.starts = 0

    def start(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        if self._stderr is not None:  # a restart after a failure: one handle at a time
            self._stderr.close()
        self._stderr = open(self.workdir / "stderr.log", "ab")  # noqa: SIM115 - closed in stop()
        self.lines = queue.Queue()
        try:
            self.proc = subprocess.Popen(self.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=self._stderr, cwd=self.workdir, env=scrubbed_env(self.workdir),
                                         start_new_session=True)
        except OSError as exc:
            self.proc = None
            raise AgentFailure(f"agent_start_failed: {exc}") from exc
        self.starts += 1
        threading.Thread(target=self._read, args=(self.proc.stdout, self.lines), daemon=True).start()

    def _read(self, stream: IO[bytes], out: queue.Queue) -> None:
        try:
            while True:
                line = stream.readline(self.max_line_bytes + 1)
                if not line:
                    break
                out.put(line)
        except (OSError, ValueError):
            pass
        out.put(_EOF)

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def send(self, msg: Mapping[str, Any]) -> None:
        if not self.alive:
            raise AgentFailure(self._exit_reason())
        data = (json.dumps(msg, separators=(",", ":"), allow_nan=False) + "\n").encode()
        try:
            assert self.proc is not None and self.proc.stdin is not None
            self.proc.stdin.write(data)
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise AgentFailure(self._exit_reason()) from exc

    def receive(self, deadline: float) -> dict[str, Any]:
        """The agent's next JSON object, or :class:`AgentFailure` (timeout, exit, garbage)."""
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise AgentFailure("timeout: per-episode time limit reached")
        try:
            line = self.lines.get(timeout=remaining)
        except queue.Empty as exc:
            raise AgentFailure("timeout: no action within the per-episode time limit") from exc
        if line is _EOF:
            if self.proc is not None:
                try:
                    self.proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    pass
            raise AgentFailure(self._exit_reason())
        if len(line) > self.max_line_bytes:
            raise AgentFailure(f"protocol_error: output line longer than {self.max_line_bytes} bytes")
        try:
            msg = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise AgentFailure(f"protocol_error: output is not JSON: {line[:120]!r}") from None
        if not isinstance(msg, dict):
            raise AgentFailure(f"protocol_error: expected a JSON object, found {type(msg).__name__}")
        return msg

    def _exit_reason(self) -> str:
        rc = None if self.proc is None else self.proc.poll()
        tail = self.stderr_tail()
        return f"agent_exited: return code {rc}" + (f"; stderr: {tail}" if tail else "")

    def stderr_tail(self, n: int = 300) -> str:
        p = self.workdir / "stderr.log"
        if not p.is_file():
            return ""
        data = p.read_bytes()[-n:]
        return data.decode("utf-8", "replace").strip().replace("\n", " | ")

    def stop(self, grace_s: float = 1.0) -> None:
        """Ask the agent to exit (``close``), then kill its process group."""
        if self.proc is not None:
            if self.alive:
                try:
                    self.send({"type": "close"})
                    assert self.proc.stdin is not None
                    self.proc.stdin.close()
                    self.proc.wait(timeout=grace_s)
                except (AgentFailure, OSError, subprocess.TimeoutExpired):
                    pass
            self.kill()
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    def kill(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass
        for s in (self.proc.stdin, self.proc.stdout):
            try:
                if s is not None:
                    s.close()
            except OSError:
                pass
        self.proc = None


class Agent:
    """Base class of a Python agent speaking the protocol on stdin/stdout.

    Override :meth:`reset` (optional) and :meth:`act`; :meth:`run` does the I/O.
    """

    def reset(self, episode: dict[str, Any], history: list[dict[str, Any]], message: dict[str, Any]) -> None:
        """A new episode begins (public fields and the target's public history)."""

    def act(self, message: dict[str, Any]) -> dict[str, Any]:
        """The next action for the last message (a reset or an observation)."""
        raise NotImplementedError

    def end(self, message: dict[str, Any]) -> None:
        """The episode is over."""

    def run(self, stdin: IO[str] | None = None, stdout: IO[str] | None = None) -> None:
        stdin = stdin or sys.stdin
        stdout = stdout or sys.stdout
        for line in stdin:
            if not line.strip():
                continue
            msg = json.loads(line)
            kind = msg.get("type")
            if kind == "close":
                return
            if kind == "end":
                self.end(msg)
                continue
            if kind == "reset":
                self.reset(msg["episode"], msg.get("history", []), msg)
            stdout.write(json.dumps(self.act(msg)) + "\n")
            stdout.flush()
