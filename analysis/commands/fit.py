"""``trustseek fit DATA --out MODEL.json``: personalise OPTIMo on a study log of one's own.

**Data.** DATA is a frame log (a CSV file in the schema of :mod:`datasets.schema`, read and
checked by :func:`datasets.read_frames`, as ``trustseek validate`` checks it) or the hybrid
trust-dynamics JSON (:func:`datasets.read_hybrid_trust`: the file, or the folder holding it). The
two are told apart by shape: a folder, a ``.json`` file, or a file whose text starts with ``[``
or ``{`` is JSON, anything else a CSV; ``--format`` says it outright. Each user's frames are cut
into W-second windows (§5.2.1, :func:`optimo.windows`), sessions one after another in log order.
A hybrid-trust trial is one window whatever W (W then only scales the default population: drift
per step), and its report before trial 1 is not used: fits and beliefs start from a uniform
belief over t_0, as the Python API does by default.

**Which fit.**

* One user in the log, or ``--user U``: :func:`optimo.fit` of that user's windows under the
  default population (:func:`optimo.default_population`) or under ``--population`` (a population
  file, or a cohort file whose population is then used). MODEL.json is the model as
  :meth:`optimo.OPTIMo.save` writes it (format ``optimo-model``; ``optimo.OPTIMo.load`` reads it).
* ``--cohort``: :func:`optimo.fit_cohort` over every user of the log, which learns a population
  (§5.2.3) and personalises each user under it; the hyperprior is the default population or
  ``--population``. MODEL.json is then a *cohort file* (below).

``--sessions A:B`` keeps the sessions of each user at positions A:B in log order (Python slice
semantics: ``0:5`` the first five, ``5:`` the rest, ``-2:`` the last two), so that the others can
be held out. Every model records what it was fitted on (data file, format, user, the session
labels used, W) under ``training["trustseek"]``.

**The cohort file** is JSON, versioned like the model files, and holds the existing serialisations
of :class:`optimo.Population` and :class:`optimo.OPTIMo`::

    {"format": "trustseek-cohort", "version": 1,
     "population": {... Population.to_dict() ...},
     "models": [{"user": <label as in the log>, "model": {... OPTIMo.to_dict() ...}}, ...],
     "pooled": {... OPTIMo.to_dict() of one Θ fitted to all users together ...},
     "summary": {... CohortFit.summary, plus "trustseek": what was fitted on what ...}}

:func:`read_model_file` reads it back (and plain model and population files, which
``trustseek infer`` also takes); in Python one user's model is
``optimo.OPTIMo.from_dict(entry["model"])`` of an entry of ``"models"``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..cli import command
from .options import input_path, integer, number, output_file, session_range
from .output import staged_file, ticking

#: Name and version of the cohort file written by ``fit --cohort``.
COHORT_FORMAT = "trustseek-cohort"
COHORT_VERSION = 1
#: The kinds of study data DATA can be (``--format``).
FRAMES, HYBRID = "frames", "hybrid-trust"
FORMATS = ("auto", FRAMES, HYBRID)
#: How many labels a message or a printed table lists before saying how many more there are.
SHOWN = 20


# ---------------------------------------------------------------------------------------------
# study data


@dataclass(frozen=True, eq=False)
class StudyData:
    """A validated frame log and where it came from (``kind``: :data:`FRAMES` or
    :data:`HYBRID`)."""

    frames: pd.DataFrame
    kind: str
    path: Path

    @property
    def users(self) -> list:
        """User labels in log order."""
        return list(pd.unique(self.frames["user"]))

    def describe(self) -> str:
        return f"{self.path} ({'frame log' if self.kind == FRAMES else 'hybrid-trust JSON'})"


def data_kind(path: Path, fmt: str = "auto") -> str:
    """:data:`FRAMES` or :data:`HYBRID`: ``fmt`` unless it is ``"auto"``, else by shape
    (:func:`datasets.formats.detect_format`)."""
    from datasets.formats import detect_format

    return fmt if fmt != "auto" else detect_format(path)


def optimo_file(path: Path) -> str | None:
    """The format name of an OPTIMo or trustseek JSON file (model, population, cohort), else
    None."""
    try:
        if path.is_file() and path.stat().st_size < 50_000_000:
            data = json.loads(path.read_text())
            fmt = data.get("format") if isinstance(data, dict) else None
            return fmt if isinstance(fmt, str) and fmt.startswith(("optimo-", "trustseek-")) \
                else None
    except (OSError, ValueError):
        pass
    return None


def read_data(path: str | Path, fmt: str = "auto") -> StudyData:
    """Read DATA (see the module docstring) as a validated frame log.

    Raises
    ------
    ValueError
        (a :class:`datasets.SchemaError` for a bad frame log or hybrid-trust file) naming the
        file and, for a frame log, the column, rows and values at fault.
    """
    from datasets import SchemaError, read_frames, read_hybrid_trust

    path = Path(path)
    kind = data_kind(path, fmt)
    if kind == FRAMES:
        if path.is_dir():
            raise ValueError(f"{path} is a folder; a frame log is one CSV file")
        try:
            frames = read_frames(path)
        except SchemaError as exc:
            raise SchemaError(f"{exc}; `trustseek validate {path}` lists every problem",
                              column=exc.column, rows=exc.rows) from None
        if frames.empty:
            raise ValueError(f"{path}: the file holds a header but no frames")
    else:
        try:
            frames = read_hybrid_trust(path).frames
        except SchemaError:
            found = optimo_file(path)
            if found:
                raise ValueError(f"{path} is an OPTIMo file (format {found!r}), not study data: "
                                 "give a frame-log CSV or the hybrid-trust JSON (trustseek "
                                 "infer takes the model first, then the data)") from None
            raise
    return StudyData(frames, kind, path)


def listing(labels, most: int = SHOWN) -> str:
    """``a, b, c`` (at most ``most`` of them, then how many more)."""
    labels = list(labels)
    shown = ", ".join(str(x) for x in labels[:most])
    return shown + (f" and {len(labels) - most} more" if len(labels) > most else "")


def find_user(data: StudyData, text: str):
    """The label of user ``text`` (as written on the command line) in ``data``."""
    for user in data.users:
        if str(user) == text:
            return user
    users = data.users
    raise ValueError(f"--user {text}: {data.path} holds no such user; its {len(users)} "
                     f"user(s): {listing(users)}")


def slice_text(sessions: slice | None) -> str:
    """``A:B`` as given (``:`` for all sessions)."""
    if sessions is None:
        return ":"
    return f"{'' if sessions.start is None else sessions.start}:" \
           f"{'' if sessions.stop is None else sessions.stop}"


def user_evidence(data: StudyData, user, window_s: float, sessions: slice | None = None):
    """The evidence windows of ``user``'s sessions ``sessions`` (all when None).

    Raises
    ------
    ValueError
        If ``sessions`` selects none of the user's sessions (the message lists them).
    """
    import optimo

    ev = optimo.windows(data.frames, window_s, user=user)
    if sessions is None:
        return ev
    chosen = ev.sessions(sessions.start, sessions.stop)
    if len(chosen) == 0:
        ids = ev.session_ids
        raise ValueError(f"--sessions {slice_text(sessions)} selects none of user {user}'s "
                         f"{len(ids)} session(s) ({listing(ids)})")
    return chosen


def counts(ev) -> dict:
    """Sessions, windows, trust reports and critiques of some evidence."""
    return {"sessions": len(ev.session_ids), "windows": len(ev),
            "feedback": int((~np.isnan(ev.f)).sum()), "critiques": int((~np.isnan(ev.c)).sum())}


# ---------------------------------------------------------------------------------------------
# model, population and cohort files


@dataclass(frozen=True, eq=False)
class ModelFile:
    """What a model, population or cohort file gives each user.

    Attributes
    ----------
    kind : {"model", "cohort", "population"}
    models : dict
        ``str(user label)`` -> (label, OPTIMo) of a cohort file's users (empty otherwise).
    default : OPTIMo
        The model of every other user: the file's one model, or the population's centre
        (:meth:`optimo.OPTIMo.from_population`).
    population : Population or None
    """

    kind: str
    default: object
    models: dict = field(default_factory=dict)
    population: object = None

    def model_for(self, user) -> tuple[object, str]:
        """The model of ``user`` and which it is: "own" (the cohort's model of that user),
        "population" (the population's centre) or "given" (the file's one model)."""
        if str(user) in self.models:
            return self.models[str(user)][1], "own"
        return self.default, "given" if self.kind == "model" else "population"


def _model_file(data) -> ModelFile:
    from optimo import OPTIMo, Population
    from optimo import model as model_module
    from optimo import population as population_module
    from optimo.files import check_format

    if not isinstance(data, dict):
        hint = " (is it study data? infer takes the model first)" if isinstance(data, list) \
            else ""
        raise ValueError(f"the file holds a JSON {type(data).__name__}, not an object{hint}")
    fmt = data.get("format")
    if fmt == model_module.FORMAT:
        return ModelFile("model", OPTIMo.from_dict(data))
    if fmt == population_module.FORMAT:
        pop = Population.from_dict(data)
        return ModelFile("population", OPTIMo.from_population(pop), population=pop)
    if fmt == COHORT_FORMAT:
        check_format(data, COHORT_FORMAT, COHORT_VERSION)
        pop = Population.from_dict(data["population"])
        if not isinstance(data["models"], list):
            raise ValueError("'models' must be a list of {'user', 'model'} objects")
        models = {}
        for j, entry in enumerate(data["models"]):
            label = entry["user"]
            if isinstance(label, bool) or not isinstance(label, (str, int)):
                raise ValueError(f"models[{j}]: user must be a string or an integer, got "
                                 f"{label!r}")
            if str(label) in models:
                raise ValueError(f"models[{j}] repeats user {label!r}")
            models[str(label)] = (label, OPTIMo.from_dict(entry["model"]))
        return ModelFile("cohort", OPTIMo.from_population(pop), models, pop)
    raise ValueError(f"format must be {model_module.FORMAT!r}, {COHORT_FORMAT!r} or "
                     f"{population_module.FORMAT!r}, got {fmt!r}")


def read_model_file(path: str | Path) -> ModelFile:
    """Read a model (``OPTIMo.save``), cohort (``fit --cohort``) or population file.

    Raises
    ------
    ValueError
        Naming the path, when the file is not JSON or not one of these formats and versions.
    """
    from optimo.files import read_json

    return read_json(path, "OPTIMo model", _model_file)


def read_population(path: str | Path):
    """The population of a population file or of a cohort file."""
    from optimo.files import read_json

    def build(data):
        found = _model_file(data)
        if found.population is None:
            raise ValueError("it holds a single model; give a population or cohort file")
        return found.population

    return read_json(path, "OPTIMo population (or trustseek cohort)", build)


def write_cohort(path: str | Path, fitted, provenance: dict) -> None:
    """Write a :class:`~optimo.cohort.CohortFit` as a cohort file (see the module docstring)."""
    from optimo.files import write_json

    write_json(path, {
        "format": COHORT_FORMAT, "version": COHORT_VERSION,
        "population": fitted.population.to_dict(),
        "models": [{"user": user, "model": model.to_dict()}
                   for user, model in fitted.models.items()],
        "pooled": None if fitted.pooled is None else fitted.pooled.to_dict(),
        "summary": {**fitted.summary, "trustseek": provenance},
    })


# ---------------------------------------------------------------------------------------------
# the command


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", metavar="DATA", type=input_path,
                   help="study data: a frame-log CSV, or the hybrid-trust JSON (file or folder)")
    p.epilog = (
        "Without --cohort MODEL.json is an optimo-model file (optimo.OPTIMo.load reads it). "
        "With --cohort it is a trustseek-cohort file, JSON of the form {\"format\": "
        "\"trustseek-cohort\", \"version\": 1, \"population\": <optimo-population>, "
        "\"models\": [{\"user\": <label>, \"model\": <optimo-model>}, ...], \"pooled\": "
        "<optimo-model>, \"summary\": {...}}. Every model keeps what it was fitted on under "
        "training.trustseek. A hybrid-trust trial is one window whatever W; its report before "
        "trial 1 is not used (beliefs start uniform).")
    p.add_argument("--out", metavar="MODEL.json", type=output_file, required=True,
                   default=argparse.SUPPRESS,
                   help="model file to write (replaced if it exists; written only when the "
                        "fit succeeds): an optimo-model JSON, or with --cohort a "
                        "trustseek-cohort JSON holding the population and every user's model")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--user", metavar="U", default=None,
                     help="the user to personalise (needed when the log holds several users "
                          "and --cohort is not given); None: the log's only user")
    who.add_argument("--cohort", action="store_true",
                     help="learn a population from all users and personalise each under it "
                          "(optimo.fit_cohort)")
    p.add_argument("--window", metavar="W", type=number(0.0, low_open=True), default=None,
                   help="window length W in seconds; None: --population's, else 3")
    p.add_argument("--sessions", metavar="A:B", type=session_range, default=None,
                   help="each user's sessions to fit, A:B by position in log order (Python "
                        "slice: 0:5 the first five, 5: the rest; write --sessions=-2: for the "
                        "last two); None: all")
    p.add_argument("--restarts", metavar="N", type=integer(1), default=10,
                   help="random restarts of each user's (first) fit")
    p.add_argument("--seed", metavar="N", type=integer(0), default=0, help="seed of the restarts")
    p.add_argument("--jobs", metavar="N", type=integer(1), default=1,
                   help="processes over which a --cohort fit spreads its users (same results "
                        "for any value)")
    p.add_argument("--population", metavar="POP.json", type=input_path, default=None,
                   help="population file (or a cohort file, for its population) to fit under; "
                        "None: the default population for W")
    p.add_argument("--format", choices=FORMATS, default="auto",
                   help="what DATA is; auto: a folder, .json file or JSON text is hybrid-trust, "
                        "anything else a frame log")


@command("fit", "personalise OPTIMo to a user of a study log (or learn a population and every "
                "user's model with --cohort); write the model file")(_args)
def run(args: argparse.Namespace) -> int:
    import optimo

    began = time.perf_counter()
    if args.jobs != 1 and not args.cohort:
        raise ValueError("--jobs spreads the users of a --cohort fit over processes; one "
                         "user's fit runs in one process")
    population = read_population(args.population) if args.population else "default"
    window = args.window
    if isinstance(population, optimo.Population):
        if window is not None and not math.isclose(window, population.window_s, rel_tol=1e-9):
            raise ValueError(f"--window {window:g} differs from the {population.window_s:g}-s "
                             f"windows the population of {args.population} describes")
        window = population.window_s
    elif window is None:
        window = 3.0
    data = read_data(args.data, args.format)
    users = data.users
    if args.cohort:
        chosen = users
    elif args.user is not None:
        chosen = [find_user(data, args.user)]
    elif len(users) == 1:
        chosen = users
    else:
        raise ValueError(f"{data.path} holds {len(users)} users ({listing(users)}); choose one "
                         "with --user U, or fit them all with --cohort")
    train, empty = {}, []
    for user in chosen:
        try:
            train[user] = user_evidence(data, user, window, args.sessions)
        except ValueError as exc:
            if not args.cohort or not str(exc).startswith("--sessions"):
                raise
            empty.append(user)
    if empty:
        raise ValueError(f"--sessions {slice_text(args.sessions)} selects no session of "
                         f"{len(empty)} user(s): {listing(empty)}")
    prior_name = (f"the population of {args.population}" if args.population
                  else "the default population")
    provenance = {"data": str(data.path), "format": data.kind, "window_s": window,
                  "sessions": slice_text(args.sessions)}
    table = pd.DataFrame([{"user": u, **counts(ev)} for u, ev in train.items()])
    print(f"data: {data.describe()}, {len(users)} user(s); W = {window:g} s, sessions "
          f"{slice_text(args.sessions)} of each user")
    if args.cohort:
        _fit_cohort(args, train, table, population, prior_name, window, provenance)
    else:
        _fit_one(args, train, table, population, prior_name, window, provenance)
    print(f"time: {time.perf_counter() - began:.1f} s in all")
    return 0


def _print_table(table: pd.DataFrame, what: str = "users", **kwargs) -> None:
    print(table.head(SHOWN).to_string(**kwargs))
    if len(table) > SHOWN:
        print(f"  ... and {len(table) - SHOWN} more {what} (all of them in the file)")


def _fit_one(args, train, table, population, prior_name, window, provenance) -> None:
    import optimo

    (user, ev), = train.items()
    row = table.iloc[0]
    print(f"user {user}: {row['sessions']} session(s) ({listing(ev.session_ids)}), "
          f"{row['windows']} windows, {row['feedback']} trust reports, {row['critiques']} "
          "critiques")
    print(f"fitting under {prior_name}: restarts {args.restarts}, seed {args.seed}")
    with ticking(f"fitting user {user}"):
        model = optimo.fit(ev, restarts=args.restarts, seed=args.seed, population=population,
                           window_s=window)
    model.summary["trustseek"] = {**provenance, "user": user, "session_ids": ev.session_ids}
    s = model.summary
    print(f"fitted in {s['seconds']:.1f} s: log-likelihood {s['loglik']:.3f}, log prior "
          f"{s['log_prior']:.3f}" + ("" if s["converged"] else " (not converged)"))
    if s["on_bounds"]:
        print(f"  note: the fit ended on the bounds of {s['on_bounds']}")
    print(f"parameters (sigma_t = {model.params.sigma_t:g} and sigma_f = "
          f"{model.params.sigma_f:g} fixed):")
    for name in optimo.PERSONAL:
        print(f"  {name:5s} {getattr(model.params, name): .6g}")
    with staged_file(args.out) as staged:  # the whole file or none
        model.save(staged)
    print(f"wrote {args.out} (an optimo-model file; next: trustseek infer {args.out} DATA "
          "--out DIR)")


def _fit_cohort(args, train, table, population, prior_name, window, provenance) -> None:
    import optimo

    _print_table(table, index=False)
    print(f"cohort fit of {len(train)} user(s), hyperprior {prior_name}: restarts "
          f"{args.restarts}, seed {args.seed}, jobs {args.jobs}")
    kwargs = dict(restarts=args.restarts, seed=args.seed, jobs=args.jobs, population=population,
                  window_s=window)
    if args.jobs == 1:          # a bar per round
        fitted = optimo.fit_cohort(train, progress=True, **kwargs)
    else:
        with ticking(f"cohort fit over {args.jobs} processes"):
            fitted = optimo.fit_cohort(train, **kwargs)
    for user, model in fitted.models.items():
        model.summary["trustseek"] = {**provenance, "user": user,
                                      "session_ids": train[user].session_ids}
    s = fitted.summary
    print(f"fitted in {s['seconds']:.1f} s: {s['rounds']} round(s)"
          + (", converged" if s["converged"] else ", not converged (see -v)")
          + f"; pooled fit {s['pooled_seconds']:.1f} s")
    if s["on_bounds"]:
        print(f"  note: fits that ended on a bound: {s['on_bounds']}")
    print("population (centre and central 95 % range of each parameter):")
    print(fitted.population.describe()[["centre", "low95", "high95"]].to_string(
        float_format=lambda v: f"{v:.4g}"))
    print("personalised parameters:")
    _print_table(fitted.table(), float_format=lambda v: f"{v:.4g}")
    cohort = {**provenance, "users": list(train),
              "session_ids": {str(u): ev.session_ids for u, ev in train.items()}}
    with staged_file(args.out) as staged:  # the whole file or none
        write_cohort(staged, fitted, cohort)
    print(f"wrote {args.out} (a trustseek-cohort file: the population, {len(fitted.models)} "
          f"user models and the pooled model; next: trustseek infer {args.out} DATA --out DIR)")
