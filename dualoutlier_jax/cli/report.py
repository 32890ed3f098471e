"""What every subcommand shares: exit codes, one-line errors, progress on stderr, JSON and files under
``--out``, and the result table of one run.

A run's outcome is a :class:`~dualoutlier_jax.status.RESULTS` member; :data:`OUTCOMES` is the one table of its exit
code and :func:`outcome` the one function that gives both the exit code and the JSON ``status`` string
(:func:`~dualoutlier_jax.status.to_json`, the member's name)."""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys
import time
from pathlib import Path

from ..io.output import fmt, json_ready, kv_table, one_line, solver_output_to_stderr
from ..status import RESULTS, from_json, to_json

PROG = "dualoutlier"

EXIT_OK = 0

EXIT_FAILED = 1

EXIT_USAGE = 2

EXIT_MISSING_DEPENDENCY = 3

EXIT_NOT_CERTIFIED = 4

#: The exit code of every outcome: ``EXIT_OK`` for a certified run alone, ``EXIT_NOT_CERTIFIED`` for everything else
#: (a run that is approximate, not proved, stopped at a limit or failed). Every member of RESULTS is here (a test keeps
#: it so), including the program-solve outcomes a run passes on (``optimal``, ``numerical_error``).
OUTCOMES = (
    (RESULTS.certified, EXIT_OK),
    (RESULTS.approximate, EXIT_NOT_CERTIFIED),
    (RESULTS.optimal, EXIT_NOT_CERTIFIED),
    (RESULTS.not_certified, EXIT_NOT_CERTIFIED),
    (RESULTS.certificate_failed, EXIT_NOT_CERTIFIED),
    (RESULTS.inliers_not_certified, EXIT_NOT_CERTIFIED),
    (RESULTS.finish_failed, EXIT_NOT_CERTIFIED),
    (RESULTS.solver_failed, EXIT_NOT_CERTIFIED),
    (RESULTS.numerical_error, EXIT_NOT_CERTIFIED),
    (RESULTS.iteration_limit, EXIT_NOT_CERTIFIED),
    (RESULTS.invalid_input, EXIT_NOT_CERTIFIED),
    (RESULTS.no_consensus, EXIT_NOT_CERTIFIED),
)


def outcome(status) -> tuple[str, int]:
    """``(JSON status, exit code)`` of a :class:`~dualoutlier_jax.status.RESULTS` member, or of the JSON ``status`` of
    a payload (read back with :func:`~dualoutlier_jax.status.from_json`): both come from here."""
    member = from_json(status) if isinstance(status, str) else status
    for known, code in OUTCOMES:
        if bool(member == known):
            return to_json(member), code
    raise ValueError(f"no exit code for {member!r}: add it to OUTCOMES")


class CLIError(Exception):
    """An error reported to the user as one line on stderr, with an exit code."""

    def __init__(self, message: str, code: int = EXIT_FAILED):
        super().__init__(message)
        self.code = code


def log(args, message: str) -> None:
    if not args.quiet:
        print(message, file=sys.stderr, flush=True)


def with_compilation(args, payload: dict) -> dict:
    """``payload`` with the run's ``seconds_total`` and ``compilation`` (:mod:`.cache`) where main() records them."""
    record = getattr(args, "compilation", None)
    return payload if record is None else {**payload, **record.fields()}


def write_json(args, payload: dict) -> None:
    text = json.dumps(json_ready(with_compilation(args, payload)), indent=1, allow_nan=False)
    if args.json == "-":
        sys.stdout.write(text + "\n")
        return
    path = Path(args.json)
    try:
        path.write_text(text + "\n")
    except OSError as error:
        raise CLIError(f"cannot write {path}: {error.strerror or error}") from None
    log(args, f"wrote {path}")


def table_to_stdout(args) -> bool:
    return args.json != "-"


def exit_code(results) -> int:
    """``EXIT_OK`` when every ``(label, status, message)`` of the run has that exit code in :data:`OUTCOMES` (``status``
    a RESULTS member or its JSON form); otherwise one line per failure on stderr (the first five, then a count) and
    the largest failing code. Called after the outputs are written, so a failed run still leaves its table and JSON."""
    failed = []
    for label, status, message in results:
        text, code = outcome(status)
        if code != EXIT_OK:
            failed.append((label, text, message, code))
    if not failed:
        return EXIT_OK
    for label, text, message, _ in failed[:5]:
        detail = f": {one_line(message)}" if message else ""
        print(f"{PROG}: error: {label}: not certified ({text}){detail}", file=sys.stderr, flush=True)
    if len(failed) > 5:
        print(f"{PROG}: error: ... and {len(failed) - 5} more runs not certified", file=sys.stderr, flush=True)
    return max(code for *_, code in failed)


def run_method(args, method: str, problem, backend: str, progress=None, **options):
    from ..algorithms.entry import remove_outliers

    with solver_output_to_stderr(args.quiet):
        return remove_outliers(problem, method, backend, progress=progress, **options)


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def _duration(seconds: float) -> str:
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f}s"
    minutes, seconds = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes}m{seconds:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"


class Progress:
    """A minimal progress line on stderr (no dependency): ``label done/total ... [elapsed, ETA]``.

    On a terminal one line is rewritten in place, with transient notes (Algorithm 1's programs) between
    steps; otherwise every step prints a full line and notes are dropped. Nothing with ``--quiet``.
    """

    def __init__(self, args, total: int, label: str):
        self.enabled = not args.quiet
        self.tty = _isatty(sys.stderr)
        self.total = int(total)
        self.label = label
        self.done = 0
        self.started = time.perf_counter()
        self._dirty = False

    def _status(self) -> str:
        elapsed = time.perf_counter() - self.started
        text = f"[{_duration(elapsed)} elapsed"
        if 0 < self.done < self.total:
            text += f", ETA {_duration(elapsed / self.done * (self.total - self.done))}"
        return text + "]"

    def note(self, text: str) -> None:
        """A transient update within the current step (terminal only)."""
        if self.enabled and self.tty:
            sys.stderr.write(f"\r\x1b[K{self.label} {self.done + 1}/{self.total} {text}")
            sys.stderr.flush()
            self._dirty = True

    def advance(self, text: str) -> None:
        self.done += 1
        if not self.enabled:
            return
        line = f"{self.label} {self.done}/{self.total} {text} {self._status()}"
        if self.tty:
            sys.stderr.write(f"\r\x1b[K{line}" + ("\n" if self.done >= self.total else ""))
            self._dirty = self.done < self.total
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.tty and self._dirty:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._dirty = False


def out_dir(args) -> Path | None:
    if getattr(args, "out", None) is None:
        return None
    path = Path(args.out)
    if path.exists() and not path.is_dir():
        raise CLIError(f"cannot write to {path}: it is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CLIError(f"cannot create {path}: {error.strerror or error}") from None
    return path


def wants_plots(args) -> bool:
    return getattr(args, "out", None) is not None and not getattr(args, "no_plots", False)


def check_matplotlib() -> None:
    if importlib.util.find_spec("matplotlib") is None:
        raise CLIError(
            "the plots need matplotlib, which is not installed: pip install 'dualoutlier_jax[bench]' "
            "(or run with --no-plots)",
            EXIT_MISSING_DEPENDENCY,
        )


def write_text(path: Path, text: str) -> Path:
    try:
        path.write_text(text)
    except OSError as error:
        raise CLIError(f"cannot write {path}: {error.strerror or error}") from None
    return path


def write_json_file(path: Path, payload: dict) -> Path:
    return write_text(path, json.dumps(json_ready(payload), indent=1, allow_nan=False) + "\n")


def write_csv(path: Path, header, rows) -> Path:
    import csv
    import io

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow(["" if v is None else (fmt(v, 6) if isinstance(v, float) else v) for v in row])
    return write_text(path, buffer.getvalue())


def load(loader, *paths):
    """Call a reader; errors it does not phrase itself (a corrupt .mat or .npz) become one line naming the files."""
    try:
        return loader(*paths)
    except Exception as error:  # the readers' own ValueError, or scipy / numpy / zipfile errors on a corrupt file
        message = str(error) or type(error).__name__
        if not any(str(p) in message for p in paths):
            kind = "" if isinstance(error, (OSError, ValueError)) else f"{type(error).__name__}: "
            message = f"cannot read {' / '.join(str(p) for p in paths)}: {kind}{message}"
        raise CLIError(message) from None


def program_progress(args):
    if args.quiet:
        return None

    def report(iteration: int, removed: int) -> None:
        print(f"  program {iteration}: {removed} removed so far", file=sys.stderr, flush=True)

    return report


METHOD_NAMES = {"iterated-dual": "Algorithm 1", "l1": "Algorithm 2", "l1-readmit": "Algorithm 2 + re-admission"}


def result_table(payload: dict, unit: str, extra=()) -> str:
    rows = [
        ("method", f"{payload['method']} ({METHOD_NAMES.get(payload['method'], payload['method'])})"),
        ("norm", payload["norm"]),
        ("backend", payload["backend"]),
        (unit, str(payload["n_measurements"])),
        ("removed", str(payload["n_removed"])),
        ("remaining", str(payload["n_remaining"])),
        ("programs solved", str(payload["n_solves"])),
        ("time (s)", fmt(payload["seconds"], 3)),
        ("delta (px)", fmt(payload["delta"], 4)),
        ("max inlier residual (px)", fmt(payload["max_inlier_residual"], 4)),
        *extra,
        ("status", payload["status"] + (f": {payload['message']}" if payload["message"] else "")),
    ]
    return kv_table(rows)


def print_advice(label: str, advice) -> None:
    """Advice where the data is out of a method's range: always on stderr (``--quiet`` too)."""
    for line in advice:
        print(f"{PROG}: warning: {label}{line}", file=sys.stderr, flush=True)
