"""One run, end to end: device, run store, sequencer; shared by the CLI, the pytest
plugin and the operator UI."""

from __future__ import annotations

import functools
import logging
import signal
import socket
import threading
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

from core.yamlspec import SpecError
from devices.protocols import Device, Traced
from procedures.uncertainty import worker_pool

from .budget import DEFAULT_MAX_DURATION_S, budget_problems, device_problems
from .calibration import OVERRIDE_OPTION, check_calibrations
from .device_setup import make_device
from .events import Listener
from .recipe import Recipe
from .record import RunStore
from .record.db.url import DbUrl
from .record.format import INDEX
from .report import ReportWriter
from .results import RunResult
from .sequencer import Sequencer
from .site import load_site

log = logging.getLogger(__name__)


class RunHandle:
    """A prepared run: the sequencer with its store, and the device it opens and closes
    around :meth:`run`. Operator requests go straight to the sequencer. ``closers`` run
    once the run has ended (the results database's writer)."""

    def __init__(
        self,
        seq: Sequencer,
        device: Device,
        closers: Sequence[Callable[[], None]] = (),
        store: RunStore | None = None,
        remote: Any = None,
    ) -> None:
        self.sequencer, self.device = seq, device
        self.closers = list(closers)
        self.store = store
        self.remote = remote  # a shared results database's writer: its status goes in the result

    def run(self) -> RunResult:
        """Open the device, run, close it. A device that cannot be opened leaves no run
        folder: nothing was measured or recorded yet (the empty record and its reserved
        space are removed) and the error goes to the caller (exit 3)."""
        try:
            with ExitStack() as stack:
                try:
                    stack.enter_context(self.device)
                except BaseException:
                    if self.store is not None:
                        self.store.discard()
                    raise
                result = self.sequencer.run()
        finally:
            self.close()
        if self.remote is not None:
            result.database = self.remote.status()
        return result

    def close(self) -> None:
        """Close what the run opened besides its record (idempotent)."""
        while self.closers:
            self.closers.pop()()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.sequencer, name)


def transducers(recipe: Recipe) -> dict[str, dict[str, Any]]:
    """The rig's transducers as the run's uncertainties assume them: per channel its
    range, stated accuracy and calibration certificate (for the certificate's
    traceability), the command output first."""
    rig = recipe.rig
    out = {}
    for s in rig.transducers:
        row: dict[str, Any] = {
            "range": f"{s.low:g} … {s.high:g} {s.unit}",
            "accuracy": str(s.accuracy) if s.accuracy is not None else "not stated",
        }
        if s.calibration is not None:
            row["calibration"] = str(s.calibration)
            row["certificate"] = s.calibration.as_dict()
        out[s.name] = row
    return out


def prepare(
    recipe: Recipe,
    device: str = "twin",
    *,
    realtime: bool = False,
    out: str | Path | None = None,
    serial: str = "",
    operator: str = "",
    listeners: Sequence[Listener] = (),
    device_options: dict[str, Any] | None = None,
    max_duration_s: float = DEFAULT_MAX_DURATION_S,
    db: str | DbUrl | None = None,
    bench: str = "",
    allow_expired_calibration: bool = False,
    uncertainty_workers: int = 1,
    customer: str = "",
    received: str = "",
    extra_meta: dict[str, Any] | None = None,
) -> RunHandle:
    """Device, run store and sequencer for one run of ``recipe`` (nothing moves yet).
    ``db``: the results database (``--db``; default ``$VALVEBENCH_DB``, else the runs
    folder's index; UrlError for an address that is not a database's); ``bench``: the
    bench's name recorded with the run (default the host name); ``uncertainty_workers``:
    processes for the steps' uncertainty trials — 1 (the default) computes them in this
    process, as a run on two cores must (a pool takes the CPU from a real-time device);
    more start a pool of them (:func:`procedures.uncertainty.worker_pool`), owned by the
    run and shut down when it ends.

    Raises SpecError for a plan the device or the limits refuse (sample rates, duration
    over ``max_duration_s``, a record that does not fit the runs folder), StoreError if
    the record cannot be created. ``customer`` and ``received`` (the date the item was
    received, YYYY-MM-DD) go on the certificate. A transducer past its calibration's due date is
    refused first (SpecError naming it), unless ``allow_expired_calibration``, which the
    record (and so the certificate) states. ``extra_meta``: more of the run's metadata for
    run.json (the part's ordering code, a repair order and its stage)."""
    calibrations = check_calibrations(recipe, allow_expired=allow_expired_calibration)
    if calibrations.problems:
        raise SpecError(calibrations.problems)
    for row in calibrations.due_soon:
        log.warning("%s: calibration %s is due on %s", row["channel"], row["id"], row["due"])
    for row in calibrations.overridden:
        log.warning(
            "%s: calibration %s expired on %s; run with %s",
            *(row["channel"], row["id"], row["due"], OVERRIDE_OPTION),
        )
    meta: dict[str, Any] = {"serial": serial, "operator": operator}
    meta["calibration_check"] = calibrations.as_meta()
    meta.update(load_site())  # the laboratory, as the certificate will name it
    meta["valve_sha256"] = recipe.valve.text_hash
    if customer:
        meta["customer"] = customer
    if received:
        meta["received"] = received
    if recipe.conditions:
        meta["conditions"] = dict(recipe.conditions)
    meta["decision_rule"] = recipe.decision_rule
    meta.update(extra_meta or {})
    meta["transducers"] = transducers(recipe)
    store = RunStore(out, recipe, meta)

    from .record.db import open_database, resolve
    from .record.db.live import LivePublisher
    from .record.db.remote import MirrorIndex, Remote

    meta["bench"] = bench or socket.gethostname()  # the store's meta: recorded with the run
    url = db if isinstance(db, DbUrl) else resolve(db, store.root)
    dev = make_device(recipe, device, realtime, device_options)
    problems = device_problems(recipe, dev.capabilities)
    problems += budget_problems(recipe, store.root, max_duration_s)
    if problems:
        raise SpecError(problems)
    # the results database: written by a worker thread, best effort (the run folder and
    # its own index are the record); the live page's progress goes there too
    remote = Remote(url, store.root)
    shared = not url.same_file(store.root / INDEX)
    if shared:
        local = open_database(None, store.root)
        assert local is not None
        store.index = MirrorIndex(local, remote)
    publisher = LivePublisher(remote, meta["bench"], recipe.valve.id)
    pool = worker_pool(uncertainty_workers) if uncertainty_workers > 1 else None
    closers: list[Callable[[], None]] = [remote.close]
    if pool is not None:
        closers.append(functools.partial(pool.shutdown, wait=True, cancel_futures=True))
    seq = Sequencer(
        recipe,
        dev,
        [store, ReportWriter(store), *listeners, publisher],
        meta=meta,
        executor=pool,
    )
    try:
        store.open(seq.run_id)
    except BaseException:
        for close in reversed(closers):
            close()
        raise
    publisher.folder = store.folder
    seq.result.record_dir = str(store.root / seq.run_id)
    if isinstance(dev, Traced):  # a bus device records its traffic in the run folder
        dev.trace_into(Path(seq.result.record_dir))
    return RunHandle(seq, dev, closers, store, remote if shared else None)


def starter(
    recipe: Recipe,
    device: str = "twin",
    *,
    for_part: Callable[[str], Recipe] | None = None,
    identity_for_part: Callable[[str], Mapping[str, Any]] | None = None,
    **options: Any,
) -> Callable[..., RunHandle]:
    """The ``start(serial, operator, model, order="", stage="", part="")`` the operator UI
    calls once the operator has confirmed the start dialog: :func:`prepare` with those,
    the UI's model listening, and ``options`` (``realtime``, ``out``, ``device_options``,
    ``extra_meta``…). A repair order and its stage, and a part's ordering code, go into
    the run's metadata (in place of those of ``extra_meta``); with a part the recipe is
    ``for_part(code)`` (its valve, recipe and limits from the parts table) and the
    device's ``part_identity`` option ``identity_for_part(code)`` (the CANopen identity
    the table states for it; None: the part states none), as ``--part CODE`` sets both."""

    def start(
        serial: str,
        operator: str,
        model: Listener,
        order: str = "",
        stage: str = "",
        part: str = "",
    ) -> RunHandle:
        meta = {k: v for k, v in (options.get("extra_meta") or {}).items() if k not in ORDER_META}
        meta.update({k: v for k, v in (("order", order), ("stage", stage), ("part", part)) if v})
        chosen = recipe
        if part:
            if for_part is None:
                raise ValueError(f"part {part!r}: this bench has no parts table to resolve it")
            chosen = for_part(part)
            identity = dict(identity_for_part(part)) if identity_for_part else {}
            device_options = {**(options.get("device_options") or {}), "part_identity": identity}
            kw = {**options, "extra_meta": meta, "device_options": device_options}
        else:
            kw = {**options, "extra_meta": meta}
        return prepare(chosen, device, serial=serial, operator=operator, listeners=[model], **kw)

    return start


#: the run metadata the start dialog sets: a repair order, its stage, the part's code
ORDER_META = ("order", "stage", "part")


def execute(
    recipe: Recipe,
    device: str = "twin",
    *,
    on_start: Callable[[Sequencer], None] | None = None,
    handle_sigint: bool = False,
    **options: Any,
) -> RunResult:
    """Run ``recipe`` on a fresh device; ``options`` as for :func:`prepare` (``out``: the
    runs folder, ``realtime``, ``serial``, ``operator``, ``listeners``,
    ``device_options``)."""
    handle = prepare(recipe, device, **options)
    if on_start:
        on_start(handle.sequencer)
    with _sigint(handle.sequencer) if handle_sigint else _nothing():
        return handle.run()


@contextmanager
def _nothing():
    yield


#: signals that end a run the way Ctrl-C does: a service manager's stop, a closed terminal
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextmanager
def _sigint(seq: Sequencer):
    """Ctrl-C (or SIGTERM, SIGHUP) once: graceful abort to safe, record closed as
    aborted. Twice: safe state at once from the handler, and the run ends within a chunk
    (exit 3). A third gives up waiting for the run. For the command line, which exits
    after the run: the signals stay caught (and ignored) once the run is over."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    presses = {"n": 0}

    def handler(signum: int, frame: Any) -> None:
        presses["n"] += 1
        name = signal.Signals(signum).name
        if presses["n"] == 1:
            log.warning("%s: aborting gracefully (again for an immediate stop)", name)
            seq.request_abort(
                "operator pressed Ctrl-C" if signum == signal.SIGINT else f"stopped by {name}"
            )
        elif presses["n"] == 2:
            log.warning("%s twice: emergency stop", name)
            seq.emergency_stop(f"{name} twice: emergency stop")
        else:
            raise KeyboardInterrupt

    for s in STOP_SIGNALS:
        signal.signal(s, handler)
    try:
        yield
    finally:
        # the run has ended, safe and recorded; the command line only prints its result
        # and exits: a press that comes late must not cut that short, nor kill the
        # process while it exits (Python puts its own handlers back to the default then,
        # but leaves an ignored signal ignored)
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)
