r"""Parameter studies: many independent variants of a scene, run locally or over a Dask cluster.

A *study* is an ordered list of variants. A :class:`Variant` is a picklable function and its
keyword parameters, ``fn(**params)``, which builds a scene, runs it and returns its measurements
(a dict of numbers and numpy arrays); any object with a ``run()`` method and a ``name`` (a future
batch of scenes in one launch, say) is a variant too. :func:`run` evaluates a study:

- ``client=None``: in this process, one variant after the other, in order;
- ``client=`` a :class:`dask.distributed.Client`: one Dask task per variant, spread over the
  cluster's workers (:class:`~dask.distributed.LocalCluster` on one machine, dask-cuda's
  ``LocalCUDACluster`` for one worker per GPU, or the address of a scheduler that workers on
  several hosts joined). Each worker runs its variants in its own process: with dask-cuda each
  worker sees only its own GPU as ``cuda:0``.

Either way the results come back as a :class:`StudyResult` in the order of the study, whatever
order the workers finished in. A task whose worker dies (killed, out of memory, a lost host) is
rescheduled by Dask's scheduler on another worker (up to ``distributed.scheduler.allowed-failures``
deaths, 3 by default); a task that raises is retried ``retries`` times; a variant that still
fails is reported with its index and name (:class:`StudyError`, or its slot holds a
:class:`VariantFailure` with ``errors="collect"``). A variant must not depend on which worker runs
it or on how often it was started: a re-run after a worker's death starts the variant again from
its parameters, so its result is the same as an uninterrupted run (Warp's kernels are
deterministic on the CPU; on a GPU to float rounding of its atomics).

Dask (``dask`` and ``distributed``, the ``wdem[study]`` extra) is imported only when a client is
given: ``import wdem.study`` and local runs need neither. See the user guide page "Parameter
studies" for how to start a cluster on several GPU hosts.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
import traceback
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

__all__ = ["Variant", "Study", "StudyResult", "StudyError", "VariantFailure", "run", "grid"]

log = logging.getLogger("wdem.study")

ERRORS = ("raise", "collect")


@dataclass(frozen=True)
class Variant:
    """One member of a study: ``fn(**params)``.

    Args:
        fn: a picklable callable (a module-level function, or an instance of a module-level class
            with ``__call__``) that builds a scene from ``params``, runs it and returns its
            measurements, typically a dict of numbers and numpy arrays. It must not rely on state
            of the calling process (a Dask worker runs it in another process, maybe on another host).
        params: keyword arguments of ``fn`` (picklable values).
        name: a label for reports and plots (default: ``fn``'s name and the parameters).
    """

    fn: Callable[..., Any]
    params: Mapping[str, Any] = field(default_factory=dict)
    name: str | None = None

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise TypeError(f"wdem.study.Variant: fn must be callable, got {type(self.fn).__name__}")
        if not isinstance(self.params, Mapping) or not all(isinstance(k, str) for k in self.params):
            raise TypeError("wdem.study.Variant: params must be a mapping of keyword names to values")
        object.__setattr__(self, "params", dict(self.params))
        if self.name is None:
            fn_name = getattr(self.fn, "__name__", type(self.fn).__name__)
            args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
            object.__setattr__(self, "name", f"{fn_name}({args})")

    def run(self) -> Any:
        """Evaluate the variant here: ``fn(**params)``."""
        return self.fn(**self.params)


def grid(fn: Callable[..., Any], fixed: Mapping[str, Any] | None = None, **axes: Iterable) -> list[Variant]:
    """The variants of a full-factorial sweep: every combination of the values of ``axes`` (the
    last axis varying fastest), each with the parameters ``fixed`` besides.

    ``grid(drop, fixed={"duration": 1.0}, ndamp=[0.1, 0.5], fric=[0.2, 0.4])`` gives four variants.
    """
    names = list(axes)
    if not names:
        raise ValueError("wdem.study.grid: give at least one swept parameter, e.g. grid(fn, ndamp=[0.1, 0.5])")
    values = [list(axes[n]) for n in names]
    for n, v in zip(names, values):
        if not v:
            raise ValueError(f"wdem.study.grid: the values of {n!r} are empty")
    fixed = dict(fixed or {})
    clash = set(fixed) & set(names)
    if clash:
        raise ValueError(f"wdem.study.grid: {sorted(clash)} are both swept and fixed; keep each in one place")
    return [Variant(fn, {**fixed, **dict(zip(names, combo))}) for combo in itertools.product(*values)]


@dataclass
class Study:
    """An ordered list of variants (:class:`Variant`, or objects with ``run()`` and ``name``)."""

    variants: list = field(default_factory=list)
    name: str = "study"

    def __post_init__(self) -> None:
        self.variants = list(self.variants)
        for i, v in enumerate(self.variants):
            _check_variant(v, i)

    def __len__(self) -> int:
        return len(self.variants)

    def __iter__(self):
        return iter(self.variants)

    def __getitem__(self, i):
        return self.variants[i]


@dataclass(frozen=True)
class VariantFailure:
    """The slot of a variant that failed (``errors="collect"``): its index in the study, its name,
    the exception's type name and message, and the formatted traceback (from the worker)."""

    index: int
    name: str
    error: str
    message: str
    traceback: str = ""

    def __str__(self) -> str:
        return f"variant {self.index} ({self.name}) failed: {self.error}: {self.message}"


class StudyError(RuntimeError):
    """Variants of a study failed. ``failures``: the :class:`VariantFailure` of each, in study order;
    ``result``: the :class:`StudyResult` with the other variants' results."""

    def __init__(self, failures: list[VariantFailure], result: "StudyResult") -> None:
        self.failures = failures
        self.result = result
        first = failures[0]
        more = f" (and {len(failures) - 1} more: indices {[f.index for f in failures[1:]]})" if len(failures) > 1 else ""
        super().__init__(f"wdem.study.run: {first}{more}. The traceback of the first:\n{first.traceback}")


@dataclass
class StudyResult(Sequence):
    """The results of a study in the study's order: ``result[i]`` is variant i's return value (or
    its :class:`VariantFailure` with ``errors="collect"``).

    Attributes:
        results: the list of results.
        names: the variants' names.
        params: the variants' parameters (empty dicts for variants that are not :class:`Variant`).
        wall_s: wall time of the whole study [s].
        where: ``"local"`` or the Dask scheduler's address.
    """

    results: list
    names: list
    params: list
    wall_s: float = 0.0
    where: str = "local"

    def __len__(self) -> int:
        return len(self.results)

    def __getitem__(self, i):
        return self.results[i]

    @property
    def failures(self) -> list[VariantFailure]:
        """The failed variants' records (empty when all succeeded)."""
        return [r for r in self.results if isinstance(r, VariantFailure)]

    @property
    def ok(self) -> bool:
        """Whether every variant succeeded."""
        return not self.failures

    def column(self, key: str) -> list:
        """``[result[key] for each variant]`` of dict results (None for failed variants)."""
        return [None if isinstance(r, VariantFailure) else r[key] for r in self.results]


def _check_variant(v: Any, i: int) -> None:
    if not callable(getattr(v, "run", None)):
        raise TypeError(f"wdem.study: variant {i} is a {type(v).__name__}; give a wdem.study.Variant(fn, params) "
                        "or an object with a run() method")


def _variants(study) -> list:
    if isinstance(study, Study):
        out = study.variants
    elif isinstance(study, Variant):
        raise TypeError("wdem.study.run: give a list of variants (or a Study), not a single Variant: run([variant])")
    else:
        try:
            out = list(study)
        except TypeError:
            raise TypeError(f"wdem.study.run: study must be a Study or a list of variants, got "
                            f"{type(study).__name__}") from None
        for i, v in enumerate(out):
            _check_variant(v, i)
    return out


def _name(v: Any, i: int) -> str:
    return str(getattr(v, "name", None) or f"variant {i}")


def _failure(i: int, v: Any, exc: BaseException, tb: str | None = None) -> VariantFailure:
    if tb is None:
        tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return VariantFailure(index=i, name=_name(v, i), error=type(exc).__name__, message=str(exc), traceback=tb)


def _evaluate(variant: Any) -> Any:
    """What a Dask worker runs for one variant (module level, so that workers import it by name)."""
    return variant.run()


def _check_dask_client(client) -> Any:
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - the extra is missing
        raise ImportError("wdem.study.run: a client needs Dask's distributed scheduler; install wdem[study] "
                          "(pip install 'wdem[study]') or run without client=") from exc
    if not isinstance(client, Client):
        raise TypeError(f"wdem.study.run: client must be a dask.distributed.Client (or None for a local run), "
                        f"got {type(client).__name__}")
    if client.status not in ("running", "newly-created"):
        raise ValueError(f"wdem.study.run: the Dask client is {client.status!r}; connect it (Client(address)) "
                         "before running the study")
    return client


def run(study, client=None, *, retries: int = 2, errors: str = "raise", timeout: float | None = None,
        resources: Mapping[str, float] | None = None) -> StudyResult:
    """Evaluate every variant of ``study`` and return their results in the study's order.

    Args:
        study: a :class:`Study` or a list of variants (:class:`Variant`, or objects with ``run()``).
        client: None to run here, in order; or a :class:`dask.distributed.Client` to run one task
            per variant on its cluster.
        retries: with a client, how often Dask re-runs a variant that raised (a worker's death is
            handled by the scheduler, not counted here); >= 0.
        errors: ``"raise"`` (after all variants ran, a :class:`StudyError` naming the failed
            indices, with the other results in its ``result``) or ``"collect"`` (a failed
            variant's slot holds its :class:`VariantFailure`).
        timeout: with a client, the longest wait for the whole study [s] (None: no limit); past
            it the unfinished tasks are cancelled and a :class:`TimeoutError` is raised.
        resources: with a client, the Dask worker resources each task needs (e.g. ``{"GPU": 1}``
            for workers started with ``--resources GPU=1``).

    Returns:
        :class:`StudyResult`.
    """
    variants = _variants(study)
    if not variants:
        raise ValueError("wdem.study.run: the study has no variants; give at least one Variant(fn, params)")
    if errors not in ERRORS:
        raise ValueError(f"wdem.study.run: errors must be one of {ERRORS}, got {errors!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"wdem.study.run: retries must be an integer >= 0, got {retries!r}")
    if timeout is not None and not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
        raise ValueError(f"wdem.study.run: timeout must be a positive number of seconds or None, got {timeout!r}")
    names = [_name(v, i) for i, v in enumerate(variants)]
    params = [dict(getattr(v, "params", {}) or {}) for v in variants]
    t0 = time.perf_counter()
    if client is None:
        if resources is not None:
            raise ValueError("wdem.study.run: resources= is for Dask workers; give a client or leave it out")
        results = []
        for i, v in enumerate(variants):
            log.info("wdem.study: variant %d/%d %s", i + 1, len(variants), names[i])
            try:
                results.append(v.run())
            except Exception as exc:  # reported with its index below
                results.append(_failure(i, v, exc))
        where = "local"
    else:
        results, where = _run_dask(_check_dask_client(client), variants, retries, timeout, resources)
    out = StudyResult(results=results, names=names, params=params, wall_s=time.perf_counter() - t0, where=where)
    if errors == "raise" and out.failures:
        raise StudyError(out.failures, out)
    return out


def _run_dask(client, variants: list, retries: int, timeout: float | None, resources) -> tuple[list, str]:
    from distributed import wait

    from distributed.protocol.pickle import dumps

    for i, v in enumerate(variants):
        try:
            dumps(v)
        except Exception as exc:
            raise TypeError(f"wdem.study.run: variant {i} ({_name(v, i)}) cannot be sent to the Dask workers "
                            f"({type(exc).__name__}: {exc}); define its function at module level and give "
                            "picklable parameters") from exc
    tag = uuid.uuid4().hex[:12]
    futures = [client.submit(_evaluate, v, key=f"wdem-study-{tag}-{i}", retries=retries, pure=False,
                             resources=dict(resources) if resources else None)
               for i, v in enumerate(variants)]
    try:
        wait(futures, timeout=timeout)
    except TimeoutError:
        client.cancel(futures)
        raise TimeoutError(f"wdem.study.run: the study did not finish within {timeout} s "
                           f"({sum(f.done() for f in futures)} of {len(futures)} variants done); "
                           "raise timeout= or check the cluster's workers") from None
    finished = [f for f in futures if f.status == "finished"]
    values = iter(client.gather(finished)) if finished else iter(())
    results = []
    for i, (v, f) in enumerate(zip(variants, futures)):
        if f.status == "finished":
            results.append(next(values))
        else:
            try:
                exc, tb = f.exception(), f.traceback()
            except Exception as lost:  # cancelled, or its result lost with the cluster
                exc, tb = lost, None
            text = "".join(traceback.format_exception(type(exc), exc, tb)) if tb is not None else ""
            results.append(_failure(i, v, exc, text))
    addr = getattr(client.scheduler, "address", None) or str(client)
    client.cancel(futures)  # release them on the cluster (results are copied here)
    return results, str(addr)
