"""`fibril run`: submit a sequence file as a queue and follow its runs live in the terminal.

Exit codes: 0 every run completed; 1 a run failed, aborted or was interrupted, or the queue
was cancelled or failed; 2 the file, a sample label or the request was refused (nothing was
started); 3 detached (the queue goes on without this terminal).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from ..client import Console, ConsoleError, InvalidRequest, LiveStream, queue_settled
from . import _remote
from ._progress import QueueView

if TYPE_CHECKING:
    from ..sequences import SequenceFile

EXIT_OK, EXIT_RUN_FAILED, EXIT_REFUSED, EXIT_DETACHED = 0, 1, 2, 3
POLL_S = 1.0  # the queue is read over HTTP this often, whatever the live stream says (frames can be skipped)
RECONNECT_S = 5.0  # a lost live stream is reopened this often
ITEM_OVER = frozenset({"completed", "aborted", "failed", "interrupted", "cancelled"})


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run", help="run a sequence (or protocol) file as a queue on a console, with live progress",
        description="Validate a sequence file, queue its runs on the console and follow them live. Exit code 0 when "
                    "every run completed, 1 when one failed or aborted, 2 when nothing could be started, 3 when "
                    "detached. Ctrl-C asks whether to abort the current run (cancelling the rest) or detach.")
    p.add_argument("file", type=Path, help="sequence or single-protocol file: .json, or .yaml/.yml (needs PyYAML)")
    p.add_argument("--sample", metavar="LABEL", help="label of the sample for every run that names none")
    p.add_argument("--name", help="name of the queue (default: the file's name)")
    p.add_argument("--check", action="store_true", help="only validate the file (and the sample labels if a console answers)")
    p.add_argument("--detach", action="store_true", help="submit the queue and exit without following it")
    _remote.add_server_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..sequence_files import SequenceFileError, load_sequence

    try:
        sequence = load_sequence(args.file)
    except SequenceFileError as exc:
        return _remote.fail(f"{exc}\nnothing was started", EXIT_REFUSED)
    unnamed = [i for i, item in enumerate(sequence.runs) if item.sample is None]
    if unnamed and not args.sample:
        where = ", ".join(f"runs[{i}]" for i in unnamed[:5]) + (" ..." if len(unnamed) > 5 else "")
        return _remote.fail(f"{args.file}: {where} name no sample; give --sample LABEL\nnothing was started", EXIT_REFUSED)
    with _remote.console(args) as con:
        return _submit(args, con, sequence)


def _submit(args: argparse.Namespace, con: Console, sequence: SequenceFile) -> int:
    try:
        body = con.queue_body(sequence, args.sample, args.name or args.file.name)
    except ConsoleError as exc:
        if args.check and exc.status_code is None:
            print(f"{args.file}: {_runs(len(sequence.runs))}, valid (sample labels not checked: {exc.message})")
            return EXIT_OK
        return _remote.fail(f"{_items_as_runs(exc.message)}\nnothing was started", EXIT_REFUSED)
    if args.check:
        print(f"{args.file}: {_runs(len(sequence.runs))}, valid; samples found on {con.url}")
        return EXIT_OK
    follow = not args.detach
    stream: LiveStream | None = None
    if follow:
        try:
            stream = con.live()  # opened before the queue exists, so no event of it is missed
        except ConsoleError as exc:
            print(f"fibril: live stream unavailable ({exc.message}); following by polling", file=sys.stderr)
    try:
        queue = con.start_queue(body)
    except ConsoleError as exc:
        if stream is not None:
            stream.close()
        msg = _items_as_runs(exc.message) if isinstance(exc, InvalidRequest) else exc.message
        return _remote.fail(f"{msg}\nnothing was started", EXIT_REFUSED)
    print(f"queue {queue['id']} ({queue['name']}): {_runs(len(queue['items']))}, rest {queue['rest_s']:g} s, "
          f"{'stops' if queue['stop_on_failure'] else 'goes on'} after a failure", flush=True)
    if not follow:
        print(f"detached; follow it in the dashboard or with `fibril runs` (queue {queue['id']})")
        return EXIT_DETACHED
    return Follower(con, queue, stream, sys.stdout, sys.stdin).follow()


def _runs(n: int) -> str:
    return f"{n} run" if n == 1 else f"{n} runs"


def _items_as_runs(message: str) -> str:
    # The server numbers a queue's runs as items[i]; the file calls them runs[i] (same order).
    return message.replace("items[", "runs[").replace("POST /api/queue: ", "")


class Follower:
    """Follows one queue to its end, drawing progress; handles Ctrl-C."""

    def __init__(self, con: Console, queue: dict[str, Any], stream: LiveStream | None, out: IO[str], stdin: IO[str]) -> None:
        self.con = con
        self.queue = queue
        self.qid = int(queue["id"])
        self.stream = stream
        self.stdin = stdin
        tty = out.isatty() and os.environ.get("TERM") != "dumb"
        self.view = QueueView(out, tty, shutil.get_terminal_size((120, 24)).columns)
        self.view.set_items(queue["items"])
        self.reported: set[int] = set()
        self._next_poll = 0.0
        self._reconnect_at = 0.0
        self._unreachable = False

    def follow(self) -> int:
        """Follow until the queue ends (its exit code) or the operator detaches."""
        try:
            while True:
                try:
                    done = self._cycle()
                except KeyboardInterrupt:
                    code = self._interrupted()
                    if code is not None:
                        return code
                    continue
                if done:
                    return self._summary()
        finally:
            if self.stream is not None:
                self.stream.close()

    def _cycle(self) -> bool:
        msg = None
        if self.stream is not None:
            try:
                msg = self.stream.recv(0.2)
            except ConsoleError as exc:
                self.view.say(f"{exc.message}; following by polling")
                self.stream = None
                self._reconnect_at = time.monotonic() + RECONNECT_S
        else:
            time.sleep(0.2)
            if time.monotonic() >= self._reconnect_at and not self._unreachable:
                self._reconnect()
        poll_now = False
        if msg is not None:
            kind = msg.get("type")
            if kind == "state":
                self.view.state(msg.get("run"))
            elif kind == "ticks":
                self.view.ticks(msg)
            elif kind == "queue" and msg.get("queue_id") == self.qid:
                poll_now = True
                if msg.get("event") in ("paused", "resumed"):
                    self.view.say(f"queue {self.qid} {msg['event']}")
            elif kind == "run" and msg.get("event") in ITEM_OVER | {"started"}:
                poll_now = True
        if poll_now or time.monotonic() >= self._next_poll:
            self._poll()
        self.view.draw()
        return queue_settled(self.queue) and self._all_reported()

    def _poll(self) -> None:
        self._next_poll = time.monotonic() + POLL_S
        try:
            self.queue = self.con.queue(self.qid)
        except ConsoleError as exc:
            if not self._unreachable:  # say it once, not every second while the console is away
                self.view.say(f"cannot read queue {self.qid}: {exc.message}; still trying")
            self._unreachable = True
            return
        if self._unreachable:
            self._unreachable = False
            self.view.say(f"the console answers again; queue {self.qid} is {self.queue['status']}"
                          + (f" ({self.queue['reason']})" if self.queue.get("reason") else ""))
        for item in sorted(self.queue["items"], key=lambda i: i["position"]):
            pos, status, rid = item["position"], item["status"], item.get("run_id")
            if rid is not None and status == "running":
                self._started(pos, rid)
            elif status in ITEM_OVER and pos not in self.reported:
                run = None
                if rid is not None:
                    self._started(pos, rid)
                    try:
                        run = self.con.run(rid)
                    except ConsoleError:
                        run = None
                    if run is not None and run["status"] not in ITEM_OVER:
                        continue  # the queue saw the end first; the run's record follows within a cycle
                self.view.ended(pos, run, status if run is None else run["status"], item.get("error"))
                self.reported.add(pos)

    def _reconnect(self) -> None:
        self._reconnect_at = time.monotonic() + RECONNECT_S
        try:
            self.stream = self.con.live(open_timeout_s=2.0)
        except ConsoleError:
            self.stream = None

    def _started(self, pos: int, run_id: int) -> None:
        line = self.view.lines[pos]
        if line.run_id == run_id:
            return
        total = None
        try:
            run = self.con.run(run_id)
            total = run["expected_ticks"] * run["period_s"]
        except ConsoleError:
            pass
        self.view.started(pos, run_id, total)

    def _all_reported(self) -> bool:
        return all(i["position"] in self.reported for i in self.queue["items"] if i["status"] in ITEM_OVER)

    def _summary(self) -> int:
        q = self.queue
        counts: dict[str, int] = {}
        for item in q["items"]:
            counts[item["status"]] = counts.get(item["status"], 0) + 1
        parts = ", ".join(f"{n} {s}" for s, n in counts.items())
        reason = f" ({q['reason']})" if q.get("reason") else ""
        self.view.say(f"queue {self.qid} {q['status']}{reason}: {parts}")
        ok = q["status"] == "completed" and all(i["status"] == "completed" for i in q["items"])
        return EXIT_OK if ok else EXIT_RUN_FAILED

    def _current_run(self) -> int | None:
        return next((i.get("run_id") for i in self.queue["items"] if i["status"] == "running"), None)

    def _interrupted(self) -> int | None:
        """Ctrl-C: ask (on a terminal) whether to abort or detach; None carries on following."""
        self.view._clear()
        if not self.stdin.isatty():
            self.view.say(f"interrupted, and stdin is not a terminal to ask on: detaching. Queue {self.qid} goes on "
                          f"on the console; cancel it with POST /api/queue/{self.qid}/cancel or from the dashboard")
            return EXIT_DETACHED
        run_id = self._current_run()
        what = f"run {run_id}" if run_id is not None else "the queue"
        try:
            sys.stderr.write(f"\n[a] abort {what} and cancel the rest of queue {self.qid}, "
                             f"[d] detach (the queue goes on), [c] keep watching (default)? ")
            sys.stderr.flush()
            answer = self.stdin.readline().strip().lower()
        except (KeyboardInterrupt, EOFError):
            answer = "d"
        if answer.startswith("a"):
            try:
                self.con.cancel_queue(self.qid)
                self.view.say(f"aborting {what}: queue {self.qid} cancelled")
            except ConsoleError as exc:
                self.view.say(f"could not cancel queue {self.qid}: {exc.message}")
            self._next_poll = 0.0
            return None
        if answer.startswith("d"):
            self.view.say(f"detached; queue {self.qid} goes on on the console")
            return EXIT_DETACHED
        return None
