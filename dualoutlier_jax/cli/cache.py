"""JAX's persistent compilation cache for the command's own run, and what the run spent compiling.

The command line is an application, so it turns JAX's on-disk cache on for its run (the library never does:
a library caller sets ``jax.config.update("jax_compilation_cache_dir", DIR)`` themselves). The directory, first
match wins: ``--no-cache`` (none), ``--cache-dir DIR``, a cache the caller already configured in JAX
(``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``: used as it is, untouched), ``$DUALOUTLIER_CACHE_DIR``, then
``$XDG_CACHE_HOME/dualoutlier_jax/jax`` (``~/.cache/dualoutlier_jax/jax``). A directory that cannot be
created or written is one warning line on stderr and a run without the cache.

:func:`compilation_cache` sets JAX's options for the run and puts the previous values back afterwards (and
JAX's cache object with them), so ``main(argv)`` called in-process leaves the caller's JAX as it found it.
:class:`CompileRecord` listens to JAX's monitoring events during the run only: the seconds spent tracing,
lowering and compiling (or loading from the cache), and the cache's requests, hits and writes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

ENV_VAR = "DUALOUTLIER_CACHE_DIR"

JAX_ENV_VAR = "JAX_COMPILATION_CACHE_DIR"

# The JAX options the command sets for its run (and restores): small and fast-compiling programs are cached too.
RUN_OPTIONS = {
    "jax_persistent_cache_min_compile_time_secs": 0.0,
    "jax_persistent_cache_min_entry_size_bytes": -1,  # -1: no size threshold, and JAX does not override it
}

# The spans JAX records around each compilation (jax._src.dispatch): tracing to a jaxpr, lowering to MLIR,
# and XLA's compilation, which includes the persistent cache's lookup and, on a hit, the load instead.
SPAN_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "backend_compile",
}

COUNT_EVENTS = {
    "/jax/compilation_cache/compile_requests_use_cache": "cache_requests",
    "/jax/compilation_cache/cache_hits": "cache_hits",
    "/jax/compilation_cache/cache_misses": "cache_writes",  # JAX records it where it writes a new entry
}

SAVED_EVENT = "/jax/compilation_cache/compile_time_saved_sec"


def add_cache_arguments(parser) -> None:
    group = parser.add_argument_group("compilation cache")
    group.add_argument(
        "--cache-dir",
        metavar="DIR",
        default=None,
        help=f"keep JAX's compiled programs in DIR between runs (default ${ENV_VAR}, else "
        "$XDG_CACHE_HOME/dualoutlier_jax/jax, i.e. ~/.cache/dualoutlier_jax/jax; a JAX_COMPILATION_CACHE_DIR "
        "already set is used as it is)",
    )
    group.add_argument(
        "--no-cache", action="store_true", help="no persistent compilation cache: every run compiles afresh"
    )


def default_cache_dir(environ=None) -> Path:
    """``$XDG_CACHE_HOME/dualoutlier_jax/jax``, or ``~/.cache/dualoutlier_jax/jax`` where ``XDG_CACHE_HOME`` is
    unset, empty or relative (the XDG specification ignores a relative one)."""
    environ = os.environ if environ is None else environ
    base = environ.get("XDG_CACHE_HOME") or ""
    root = Path(base) if os.path.isabs(base) else Path.home() / ".cache"
    return root / "dualoutlier_jax" / "jax"


@dataclasses.dataclass(frozen=True)
class CacheChoice:
    """Where the run's cache lives (``directory`` None: no cache) and which setting chose it (``source``)."""

    directory: str | None
    source: str  # --no-cache, --cache-dir, JAX_COMPILATION_CACHE_DIR, jax.config, DUALOUTLIER_CACHE_DIR, default

    @property
    def caller_owned(self) -> bool:
        """The caller configured JAX's cache before the command: the command leaves it as it is."""
        return self.source in (JAX_ENV_VAR, "jax.config")


def resolve_cache_dir(cache_dir=None, no_cache=False, environ=None, jax_dir=None) -> CacheChoice:
    """The run's cache directory: ``--no-cache`` > ``--cache-dir`` > JAX's own setting (``jax_dir``, from
    ``JAX_COMPILATION_CACHE_DIR`` or the caller's ``jax.config``) > ``$DUALOUTLIER_CACHE_DIR`` > the default."""
    environ = os.environ if environ is None else environ
    if no_cache:
        return CacheChoice(None, "--no-cache")
    if cache_dir:
        return CacheChoice(str(Path(cache_dir).expanduser()), "--cache-dir")
    if jax_dir:
        source = JAX_ENV_VAR if environ.get(JAX_ENV_VAR) == jax_dir else "jax.config"
        return CacheChoice(str(jax_dir), source)
    if environ.get(ENV_VAR):
        return CacheChoice(str(Path(environ[ENV_VAR]).expanduser()), ENV_VAR)
    return CacheChoice(str(default_cache_dir(environ)), "default")


def check_writable(directory: str) -> str | None:
    """None when ``directory`` exists (created if needed) and a file can be written in it, else why not."""
    try:
        Path(directory).mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".write-check-"):
            pass
    except OSError as error:
        return error.strerror or str(error)
    return None


def _union_seconds(spans) -> float:
    """The length of the union of ``(start, end)`` intervals (nested or overlapping spans count once)."""
    total, reach = 0.0, None
    for start, end in sorted(spans):
        if reach is None or start > reach:
            total += end - start
            reach = end
        elif end > reach:
            total += end - reach
            reach = end
    return total


class CompileRecord:
    """JAX's compilation events during one run (listeners registered by :meth:`listen`, removed after it)."""

    def __init__(self, choice: CacheChoice, enabled: bool, started: float, problem: str | None = None):
        self.choice, self.enabled, self.started, self.problem = choice, enabled, started, problem
        self.spans = {kind: [] for kind in SPAN_EVENTS.values()}
        self.counts = dict.fromkeys(COUNT_EVENTS.values(), 0)
        self.saved = 0.0

    def _on_span(self, event, start, end, **_):
        kind = SPAN_EVENTS.get(event)
        if kind is not None:
            self.spans[kind].append((float(start), float(end)))

    def _on_event(self, event, **_):
        name = COUNT_EVENTS.get(event)
        if name is not None:
            self.counts[name] += 1

    def _on_duration(self, event, duration, **_):
        if event == SAVED_EVENT:
            self.saved += float(duration)

    @contextlib.contextmanager
    def listen(self):
        from jax import monitoring

        monitoring.register_event_time_span_listener(self._on_span)
        monitoring.register_event_listener(self._on_event)
        monitoring.register_event_duration_secs_listener(self._on_duration)
        try:
            yield self
        finally:
            monitoring.unregister_event_duration_listener(self._on_duration)
            monitoring.unregister_event_listener(self._on_event)
            monitoring.unregister_event_time_span_listener(self._on_span)

    def summary(self) -> str:
        """For the 'done' line: the compiling seconds and where the cache is (and which setting put it there)."""
        fields = self.fields()["compilation"]
        text = f"compiling {fields['compile_seconds']:.1f} s; "
        if not self.enabled:
            return text + "no compilation cache"
        origin = f" (from {self.choice.source}, as configured)" if self.choice.caller_owned else ""
        return (
            text
            + f"compilation cache {self.choice.directory}{origin}: {fields['cache_hits']} loaded, "
            + (f"{fields['cache_writes']} written")
        )

    def fields(self) -> dict:
        """The JSON's ``seconds_total`` (since the command started) and ``compilation`` (what JAX reported)."""
        every = [span for spans in self.spans.values() for span in spans]
        requests, hits = self.counts["cache_requests"], self.counts["cache_hits"]
        compilation = {
            "cache_dir": self.choice.directory if self.enabled else None,
            "cache_source": self.choice.source,
            "cache_error": self.problem,
            "compile_seconds": _union_seconds(every),
            "trace_seconds": _union_seconds(self.spans["trace"]),
            "lower_seconds": _union_seconds(self.spans["lower"]),
            "backend_compile_seconds": _union_seconds(self.spans["backend_compile"]),
            "executables": len(self.spans["backend_compile"]),
        }
        # JAX counts lookups even where no directory is set: the counts mean something with a cache only.
        compilation.update(
            cache_requests=requests if self.enabled else None,
            cache_hits=hits if self.enabled else None,
            cache_misses=requests - hits if self.enabled else None,
            cache_writes=self.counts["cache_writes"] if self.enabled else None,
            compile_seconds_saved=self.saved if self.enabled else None,
        )
        return {"seconds_total": time.perf_counter() - self.started, "compilation": compilation}


def _warn(message: str) -> None:
    print(f"dualoutlier: warning: {message}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _jax_options(values: dict):
    """Set JAX options for the block, then restore them; JAX's cache object is reset on both sides so that it
    is built from the options in force (JAX builds it once, at the first compilation after a reset)."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as jax_cache

    previous = {name: getattr(jax.config, name) for name in values}
    try:
        for name, value in values.items():
            jax.config.update(name, value)
        jax_cache.reset_cache()
        yield
    finally:
        for name, value in previous.items():
            jax.config.update(name, value)
        jax_cache.reset_cache()


@contextlib.contextmanager
def compilation_cache(args, started: float):
    """The run's cache and its :class:`CompileRecord` (also ``args.compilation``, for the JSON writers)."""
    import jax

    jax_dir = jax.config.jax_compilation_cache_dir
    choice = resolve_cache_dir(getattr(args, "cache_dir", None), getattr(args, "no_cache", False), jax_dir=jax_dir)
    options, enabled, problem = None, False, None
    if choice.source == "--no-cache":
        if jax_dir and jax.config.jax_enable_compilation_cache:  # the caller's cache, off for this run only
            options = {"jax_enable_compilation_cache": False}
    elif choice.caller_owned:  # said on the 'done' line (summary): an early error stays the only stderr line
        enabled = bool(jax.config.jax_enable_compilation_cache)
    else:
        problem = check_writable(choice.directory)
        if problem is not None:
            _warn(f"cannot use the compilation cache {choice.directory} ({problem}); running without it")
        else:
            options = {"jax_compilation_cache_dir": choice.directory, "jax_enable_compilation_cache": True}
            options.update(RUN_OPTIONS)
            enabled = True
    record = CompileRecord(choice, enabled, started, problem)
    args.compilation = record
    with contextlib.ExitStack() as stack:
        if options is not None:
            stack.enter_context(_jax_options(options))
        stack.enter_context(record.listen())
        yield record
