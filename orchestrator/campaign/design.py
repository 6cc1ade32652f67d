"""The design of a campaign: ``--vary`` specifications parsed into :class:`Variation` and
turned into one :class:`RunSpec` per run (:func:`make_design`), all decided before any run
starts and deterministic from the scenario and the campaign seed, so run ``k`` is the same
run whenever and wherever it is executed (what :func:`~orchestrator.campaign.run_campaign`'s
``resume`` relies on). The syntax is in :mod:`orchestrator.campaign`.
"""

from __future__ import annotations

import itertools
import math
import re
import zlib
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np

from ..scenario import QUANTITY_UNITS, Scenario, parse_quantity
from ..seeds import SEED_MAX

from fmus.errors import AirbearingError, is_flag, is_whole

__all__ = ["CampaignError", "Variation", "RunSpec", "parse_vary", "make_design", "parse_value", "MAX_RUNS"]

#: the most runs (and grid points) a campaign holds in memory unless told more (``--max-runs``)
MAX_RUNS = 100_000


class CampaignError(AirbearingError, ValueError):
    """A campaign that cannot be set up (a bad ``--vary``, an unknown parameter, no runs)."""


# -- variations and the design -------------------------------------------------------------------

_CALL = re.compile(r"^\s*(uniform|normal|linspace)\s*\((.*)\)\s*$")


def parse_value(text: str) -> Any:
    """A value as written on the command line: a number with an optional unit in SI, an int
    for plain digits, else the string (a String parameter).

    Examples
    --------
    >>> parse_value("2"), parse_value("0.5"), parse_value("FKEqb")
    (2, 0.5, 'FKEqb')
    """
    text = text.strip()
    parsed = parse_quantity(text)
    if not isinstance(parsed, str):
        return parsed
    try:
        return int(text) if re.fullmatch(r"[-+]?\d+", text) else float(text)
    except ValueError:
        return text


def _number(text: str, spec: str) -> float:
    """A range's or a distribution's number: finite (``nan:3`` made every run fail, one by one)."""
    v = parse_value(text)
    if isinstance(v, str):
        raise CampaignError(f"--vary {spec!r}: {text.strip()!r} is not a number (units: {', '.join(QUANTITY_UNITS)})")
    if not math.isfinite(v):
        raise CampaignError(f"--vary {spec!r}: {text.strip()!r} is not a finite number: a range or a distribution "
                            "needs finite numbers")
    return float(v)


@dataclass(frozen=True)
class Variation:
    """One ``--vary``: what is varied and how.

    Attributes
    ----------
    name : str
        ``"seed"`` or ``"component.variable"``.
    kind : str
        ``seed``, ``spread`` (``a:b`` over the runs), ``list``, ``uniform`` or ``normal``.
    args : tuple
        ``(base,)``, ``(a, b)``, the list's values, ``(a, b)`` or ``(mean, sigma)``.
    spec : str
        The text it was parsed from.
    """

    name: str
    kind: str
    args: tuple
    spec: str

    @property
    def is_grid(self) -> bool:
        return self.kind == "list"


def parse_vary(spec: str, max_points: int = MAX_RUNS) -> Variation:
    """Parse one ``--vary`` specification (see the module docstring).

    ``max_points`` bounds the ``n`` of ``a:b:n`` and ``linspace(a, b, n)`` (the values are
    held in memory).

    Raises
    ------
    CampaignError
    """
    if not isinstance(spec, str):
        raise CampaignError(f"a --vary specification is a string such as 'plant.J_xx=1.0:2.0:5', not {spec!r}")
    name, sep, rhs = spec.partition("=")
    name = name.strip()
    if name == "seed":
        if not sep:
            return Variation("seed", "seed", (None,), spec)
        base = parse_value(rhs)
        if not isinstance(base, int) or base < 0:
            raise CampaignError(f"--vary {spec!r}: the seed base must be an integer >= 0")
        return Variation("seed", "seed", (base,), spec)
    if not sep or not rhs.strip() or "." not in name:
        raise CampaignError(f"--vary {spec!r} must be 'seed' or COMPONENT.VARIABLE=VALUES "
                            "(a:b, a:b:n, linspace(a,b,n), v1,v2,..., uniform(a,b), normal(m,s))")
    m = _CALL.match(rhs)
    unknown = re.match(r"^\s*([A-Za-z_]\w*)\s*\(", rhs)
    if not m and unknown:
        raise CampaignError(f"--vary {spec!r}: unknown function {unknown.group(1)}; use uniform(a,b), normal(m,s) "
                            "or linspace(a,b,n)")
    if m:
        fn, inner = m.group(1), [p for p in m.group(2).split(",")]
        if fn == "linspace":
            if len(inner) != 3:
                raise CampaignError(f"--vary {spec!r}: linspace takes (a, b, n)")
            n = parse_value(inner[2])
            if not isinstance(n, int) or n < 1:
                raise CampaignError(f"--vary {spec!r}: n must be an integer >= 1")
            _check_points(spec, n, max_points)
            return Variation(name, "list", tuple(np.linspace(_number(inner[0], spec), _number(inner[1], spec),
                                                             n).tolist()), spec)
        if len(inner) != 2:
            raise CampaignError(f"--vary {spec!r}: {fn} takes two arguments")
        a, b = _number(inner[0], spec), _number(inner[1], spec)
        if fn == "uniform" and not b > a:
            raise CampaignError(f"--vary {spec!r}: uniform(a, b) needs b > a")
        if fn == "normal" and not b >= 0:
            raise CampaignError(f"--vary {spec!r}: normal(m, s) needs s >= 0")
        return Variation(name, fn, (a, b), spec)
    if ":" in rhs:
        parts = rhs.split(":")
        if len(parts) == 2:
            return Variation(name, "spread", (_number(parts[0], spec), _number(parts[1], spec)), spec)
        if len(parts) == 3:
            n = parse_value(parts[2])
            if not isinstance(n, int) or n < 1:
                raise CampaignError(f"--vary {spec!r}: in a:b:n, n must be an integer >= 1")
            _check_points(spec, n, max_points)
            return Variation(name, "list", tuple(np.linspace(_number(parts[0], spec), _number(parts[1], spec),
                                                             n).tolist()), spec)
        raise CampaignError(f"--vary {spec!r}: write a:b or a:b:n")
    items = rhs.split(",")
    if any(not v.strip() for v in items):
        raise CampaignError(f"--vary {spec!r}: an empty value in the list; write v1,v2,... with a value between "
                            "every two commas")
    return Variation(name, "list", tuple(parse_value(v) for v in items), spec)


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: everything that determines it.

    Attributes
    ----------
    index : int
        0-based run number.
    seed : int or None
        Given to the scenario's ``seed_parameters``.
    parameters : dict
        ``"component.variable"`` -> value (SI), on top of the scenario's.
    """

    index: int
    seed: Optional[int]
    parameters: dict = field(default_factory=dict)


def _draws(v: Variation, n: int, campaign_seed: int) -> list[float]:
    rng = np.random.default_rng(np.random.SeedSequence([int(campaign_seed), zlib.crc32(v.name.encode())]))
    if v.kind == "uniform":
        return rng.uniform(v.args[0], v.args[1], n).tolist()
    return rng.normal(v.args[0], v.args[1], n).tolist()


def _check_points(spec: str, n: int, max_points: int) -> None:
    if n > max_points:
        raise CampaignError(f"--vary {spec!r}: {n} points are more than a campaign holds (--max-runs {max_points}); "
                            "raise --max-runs if you mean it")


def check_variations(variations: object) -> None:
    """A sequence of :class:`Variation` (a string is a specification still to parse: :func:`parse_vary`)."""
    if isinstance(variations, Variation):
        raise CampaignError("variations must be a sequence of Variation: put the one in a list")
    if not isinstance(variations, (list, tuple)) or not all(isinstance(v, Variation) for v in variations):
        raise CampaignError(f"variations must be a sequence of Variation (parse_vary(spec) makes one from a "
                            f"--vary specification), not {variations!r}"[:300])


def make_design(scenario: Scenario, variations: Sequence[Variation], runs: Optional[int] = None,
                grid: bool = False, campaign_seed: int = 0, max_runs: int = MAX_RUNS) -> list[RunSpec]:
    """The runs of a campaign.

    Parameters
    ----------
    scenario : Scenario
        Its ``seed`` is the base of ``--vary seed`` and every run's seed otherwise.
    variations : sequence of Variation
    runs : int, optional
        Number of runs (with ``grid``: per grid point); default 10, 1 with ``grid``, and as many
        as the longest list when every variation is a list. Runs that would be identical (the
        same parameters and seed) are refused.
    grid : bool
        Full factorial of the list variations.
    campaign_seed : int
        Seed of the random draws.
    max_runs : int
        The most runs the design may hold (checked before anything is built).

    Raises
    ------
    CampaignError
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"make_design needs a Scenario (orchestrator.scenario.load_scenario), not "
                        f"{type(scenario).__name__}")
    check_variations(variations)
    for name, value in (("runs", runs), ("max_runs", max_runs)):
        if value is not None and not is_whole(value):
            raise CampaignError(f"{name} = {value!r} must be a whole number")
    if not is_whole(campaign_seed) or campaign_seed < 0:
        raise CampaignError(f"campaign_seed = {campaign_seed!r} must be a whole number >= 0 (--campaign-seed)")
    if not is_flag(grid):
        raise CampaignError(f"grid = {grid!r} is not allowed: it must be True or False")
    names = [v.name for v in variations]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise CampaignError(f"--vary names {', '.join(dup)} more than once")
    if runs is None:  # default 10 (1 per grid point); a design of lists alone: one run per value
        only_lists = bool(variations) and all(v.kind == "list" for v in variations)
        runs = 1 if grid else (max(len(v.args) for v in variations) if only_lists else 10)
    if runs < 1:
        raise CampaignError(f"--runs {runs}: a campaign needs at least one run")
    lists = [v for v in variations if v.is_grid]
    if grid:
        spread = [v.spec for v in variations if v.kind == "spread"]
        if spread:
            raise CampaignError(f"--grid needs the number of points: write a:b:n instead of {spread[0]!r}")
        n = math.prod(len(v.args) for v in lists) * runs
    else:
        n = runs
    if n > max_runs:
        raise CampaignError(f"the campaign has {n} runs, more than it holds (--max-runs {max_runs}); "
                            "raise --max-runs if you mean it")
    points = (list(itertools.product(*[v.args for v in lists])) if lists else [()]) if grid else None
    seed_var = next((v for v in variations if v.kind == "seed"), None)
    # (a seed parameter with a value of its own keeps it: whether any seed parameter is left for --vary seed is
    # checked against the system's, orchestrator.campaign.execute.prepare_job)
    base = (seed_var.args[0] if seed_var.args[0] is not None else (scenario.seed or 0)) if seed_var else None
    columns: dict[str, list] = {}
    for v in variations:
        if v.kind == "spread":
            columns[v.name] = np.linspace(v.args[0], v.args[1], n).tolist()
        elif v.kind in ("uniform", "normal"):
            columns[v.name] = _draws(v, n, campaign_seed)
        elif v.kind == "list":
            if grid:
                j = lists.index(v)
                columns[v.name] = [points[i // runs][j] for i in range(n)]
            else:
                columns[v.name] = [v.args[i % len(v.args)] for i in range(n)]
    if base is not None and base + n - 1 > SEED_MAX:
        raise CampaignError(f"--vary seed from {base} over {n} runs reaches seed {base + n - 1}, past the largest "
                            f"FMI Integer {SEED_MAX}; start from a smaller seed")
    design = []
    seen: dict = {}
    for i in range(n):
        seed = base + i if seed_var else scenario.seed
        run = RunSpec(i, seed, {name: col[i] for name, col in columns.items()})
        key = (repr(seed), tuple(sorted((k, repr(v)) for k, v in run.parameters.items())))
        if key in seen and not (n > 1 and not variations):  # (nothing varied at all: the caller says so)
            why = ("--runs {runs} per grid point" if grid else
                   "--runs {runs} with a list of {m} value(s)").format(runs=runs, m=max(
                       (len(v.args) for v in lists), default=0))
            raise CampaignError(f"runs {seen[key]} and {i} of the campaign would be identical (the same parameters "
                                f"and seed {seed}: {why}, and nothing else varies between them); add --vary seed "
                                "for a noise realisation per run, or give as many runs as the list has values")
        seen.setdefault(key, i)
        design.append(run)
    return design


