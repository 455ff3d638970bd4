"""The registry of experiments, in the style of dm_control's ``@SUITE.add``.

An experiment is a function that yields the :class:`Run` s of one thesis table or figure,
registered with its report section in one place::

    @EXPERIMENTS.add("gait", section="Sec. 5.6", title="...", table="windows")
    def gait() -> Iterator[Run]:
        yield Run("gait_r1", "gait", settings, label="5.6 gait, r = 1", figure="Gait, r = 1")

A sweep registers one run per swept value (:meth:`ExperimentRegistry.sweep`). Experiments may
share runs (thesis tables reuse them): a run with the same key, or with a different key but the
same conditions (:meth:`Run.conditions`), is simulated once and the later key is an alias of the
first (:meth:`ExperimentRegistry.aliases`). Adding a run or an experiment is one edit, in
:mod:`kneebrace.experiments.chapter5`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from typing import Literal, get_args

from kneebrace.control.inverse_plant import InversePlantVariant
from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.settings import BraceSettings
from kneebrace.simulation import Flexion

__all__ = [
    "Experiment",
    "ExperimentRegistry",
    "Run",
    "TABLE_KINDS",
    "TableKind",
]

#: How the report shows an experiment's runs (kneebrace.experiments.report): a sweep table and
#: figure, the first/last-window table (Table 5.1), base runs beside their replicates, runs
#: beside their largest force step, the phases where the learned signal zig-zags; None: the runs
#: appear only in the thesis comparison table and the figures.
TableKind = Literal["sweep", "windows", "replicates", "force_steps", "chatter"]
TABLE_KINDS: tuple[str, ...] = get_args(TableKind)


@dataclass(frozen=True)
class Run:
    """One closed-loop simulation of the plan.

    Attributes
    ----------
    key:
        Name of the run in ``results.json`` (and in ``thesis_reference.csv`` where the thesis
        reports it).
    flexion:
        Fixed flexion angle (deg) or ``"gait"``.
    settings:
        The brace settings as declared.
    slew_rate_nmax_per_s:
        PAM slew rate in N_max/s (thesis Sec. 5.5); None = the thesis's ideal actuator (the
        supervisor's 5120 N/s ceiling is then the only rate limit).
    relaxation:
        Inverse-plant relaxation (1 = literal Eq. 4.1).
    inverse_plant_identification:
        How the inverse plant is identified (:func:`kneebrace.loop.
        identify_patient_inverse_plant`): ``"fine"`` (default) or the thesis's ``"thesis"``.
    perturbation_seed:
        If set, the AP load is multiplied by ``1 + PERTURBATION * noise`` (seeded): a replicate
        that differs from the base run only at round-off level, to measure the loop's
        sensitivity.
    label:
        How the report names the run in its experiment's table (the key if empty).
    figure:
        Title of the run's time-series figures in the report; None: no figures, and the time
        series is not kept.
    """

    key: str
    flexion: Flexion
    settings: BraceSettings
    slew_rate_nmax_per_s: float | None = None
    relaxation: float = 0.5
    inverse_plant_identification: InversePlantVariant = "fine"
    perturbation_seed: int | None = None
    label: str = ""
    figure: str | None = None

    @property
    def keep_series(self) -> bool:
        """Whether the runner keeps the time series (for the figures)."""
        return self.figure is not None

    @property
    def name(self) -> str:
        """The label, or the key where there is none."""
        return self.label or self.key

    def conditions(self) -> tuple[object, ...]:
        """Everything the simulation depends on: runs with equal conditions are one run."""
        return (
            self.flexion,
            self.settings,
            self.slew_rate_nmax_per_s,
            self.relaxation,
            self.inverse_plant_identification,
            self.perturbation_seed,
        )

    def simulation_settings(self) -> BraceSettings:
        """The settings simulated: :attr:`settings` with the slew rate applied, N/s."""
        if self.slew_rate_nmax_per_s is None:
            return self.settings
        return self.settings.replace(slew_rate_n_per_s=self.slew_rate_nmax_per_s * PAM_MAX_FORCE_N)


@dataclass(frozen=True)
class Experiment:
    """One registered experiment: its runs and its section of the report.

    Attributes
    ----------
    name:
        Registry name (also the name of its optional prose file,
        ``kneebrace/data/experiments/sections/<name>.md``).
    section:
        Where the thesis has it (``"Sec. 5.2"``, ``"Table 5.1"``), or ``"ours"``.
    title:
        Heading of its report section.
    build:
        Yields its runs.
    table:
        How the report shows the runs (:data:`TableKind`), None for no section of its own.
    values:
        For a sweep: the swept values, one run each, in order.
    xlabel:
        For a sweep: the axis label of its figure.
    figure:
        For a sweep: the file name of its figure.
    """

    name: str
    section: str
    title: str
    build: Callable[[], Iterable[Run]]
    table: TableKind | None = None
    values: tuple[float, ...] = ()
    xlabel: str = ""
    figure: str | None = None

    def runs(self) -> tuple[Run, ...]:
        """Its runs, as declared."""
        return tuple(self.build())


class ExperimentRegistry:
    """Experiments by name, in the order they were registered."""

    def __init__(self) -> None:
        self._experiments: dict[str, Experiment] = {}
        self._plan: tuple[list[Run], dict[str, str]] | None = None
        self._building: list[str] = []

    def _register(self, experiment: Experiment) -> None:
        if experiment.name in self._experiments:
            raise ValueError(f"experiment {experiment.name!r} registered twice")
        if experiment.table is not None and experiment.table not in TABLE_KINDS:
            raise ValueError(f"{experiment.name}: table must be one of {TABLE_KINDS}")
        self._experiments[experiment.name] = experiment
        self._plan = None

    def add(
        self, name: str, *, section: str, title: str, table: TableKind | None = None
    ) -> Callable[[Callable[[], Iterable[Run]]], Callable[[], Iterable[Run]]]:
        """Register the decorated function, which yields the experiment's runs."""

        def decorator(build: Callable[[], Iterable[Run]]) -> Callable[[], Iterable[Run]]:
            self._register(Experiment(name, section, title, build, table))
            return build

        return decorator

    def sweep(
        self,
        name: str,
        *,
        values: Iterable[float],
        section: str,
        title: str,
        xlabel: str,
        figure: str,
    ) -> Callable[[Callable[[float], Run]], Callable[[float], Run]]:
        """Register the decorated function, which makes the run of one swept value."""
        swept = tuple(values)

        def decorator(make: Callable[[float], Run]) -> Callable[[float], Run]:
            def build() -> Iterator[Run]:
                return (make(v) for v in swept)

            self._register(Experiment(name, section, title, build, "sweep", swept, xlabel, figure))
            return make

        return decorator

    def __iter__(self) -> Iterator[Experiment]:
        return iter(self._experiments.values())

    def __len__(self) -> int:
        return len(self._experiments)

    def __getitem__(self, name: str) -> Experiment:
        return self._experiments[name]

    def names(self) -> list[str]:
        """Registered experiment names, in order."""
        return list(self._experiments)

    def _runs_of(self, experiment: Experiment) -> tuple[Run, ...]:
        self._building.append(experiment.name)
        try:
            return experiment.runs()
        finally:
            self._building.pop()

    def declared_runs(self) -> list[Run]:
        """Every run of every experiment as declared, in order (shared runs more than once)."""
        return [run for experiment in self for run in self._runs_of(experiment)]

    def run(self, key: str) -> Run:
        """The first declared run named ``key``, for an experiment that reuses a run of one
        registered before it.

        Raises
        ------
        KeyError
            If no experiment registered before the one being built declares ``key``.
        """
        for experiment in self:
            if experiment.name in self._building:
                break
            for run in self._runs_of(experiment):
                if run.key == key:
                    return run
        raise KeyError(f"no run {key!r} is registered before the experiment that asks for it")

    def _resolve(self) -> tuple[list[Run], dict[str, str]]:
        if self._plan is not None:
            return self._plan
        canonical: dict[tuple[object, ...], Run] = {}
        by_key: dict[str, Run] = {}
        aliases: dict[str, str] = {}
        for run in self.declared_runs():
            known = by_key.get(run.key)
            if known is not None and known.conditions() != run.conditions():
                raise ValueError(f"two different runs are both called {run.key!r}")
            by_key.setdefault(run.key, run)
            first = canonical.setdefault(run.conditions(), run)
            if first.key != run.key:
                aliases[run.key] = first.key
            if run.keep_series and not first.keep_series:
                canonical[run.conditions()] = replace(first, figure=run.figure)
        self._plan = (list(canonical.values()), aliases)
        return self._plan

    def plan(self) -> list[Run]:
        """Every distinct run once, in the order first declared (keeping the time series where
        any of its declarations has a figure)."""
        return list(self._resolve()[0])

    def aliases(self) -> dict[str, str]:
        """Declared keys that are the same run as an earlier key, ``{alias: key run}``."""
        return dict(self._resolve()[1])

    def canonical(self, key: str) -> str:
        """The key under which the run named ``key`` is simulated."""
        return self._resolve()[1].get(key, key)
