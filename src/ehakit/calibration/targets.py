"""The paper's table cells and the role each plays in the calibration.

The posterior calibration (:mod:`ehakit.evidence`) fits all 27 baseline cells
(:func:`baseline_cells`) and predicts ESMOBC's nine. The roles below are those of the
superseded CMA-ES fit (``paper-rig``: Tables 2 and 4 fitted, Table 3 held out), kept
because the ``paper-rig`` preset's provenance uses them. The numbers come from the shipped
scenario files (``[paper]`` tables).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ehakit.scenario import load_scenario

BASELINES = ("pid", "pidvff", "stw")
PREDICTED = ("esmobc",)
FIT_SCENARIOS = ("slow-light", "fast-light")
HOLDOUT_SCENARIOS = ("slow-heavy",)
SCENARIOS = ("slow-light", "slow-heavy", "fast-light")
# Index name in the paper tables -> column of the batch table (degrees).
INDEX_COLUMNS = {"Me": "Me_deg", "mu": "mu_deg", "sigma": "sigma_deg"}
ROLES = ("fit", "holdout", "prediction")


@dataclass(frozen=True)
class Cell:
    """One number of Tables 2-4: ``paper`` in degrees, and its role in the calibration."""

    table: int
    scenario: str
    controller: str
    index: str
    paper: float
    role: str

    @property
    def key(self) -> tuple[str, str, str]:
        """``(scenario, controller, index)``."""
        return (self.scenario, self.controller, self.index)

    def to_dict(self) -> dict:
        """Plain data (the calibration.json layout, without ``sim``)."""
        return asdict(self)


def role_of(scenario: str, controller: str) -> str:
    """``fit``, ``holdout`` or ``prediction`` for a scenario/controller pair."""
    if controller in PREDICTED:
        return "prediction"
    if scenario in FIT_SCENARIOS:
        return "fit"
    return "holdout"


def paper_cells() -> list[Cell]:
    """All 36 cells of Tables 2-4, in table order (controllers, then Me, mu, sigma)."""
    cells = []
    for name in SCENARIOS:
        scen = load_scenario(name)
        for controller in (*BASELINES, *PREDICTED):
            values = scen.paper[controller]
            for index in INDEX_COLUMNS:
                cells.append(
                    Cell(
                        table=scen.paper_table,
                        scenario=name,
                        controller=controller,
                        index=index,
                        paper=float(values[index]),
                        role=role_of(name, controller),
                    )
                )
    return sorted(cells, key=lambda c: c.table)


def fit_cells() -> list[Cell]:
    """The 18 fitted cells (Tables 2 and 4, baselines): the only paper numbers the fit sees."""
    return [c for c in paper_cells() if c.role == "fit"]


def baseline_cells() -> list[Cell]:
    """The 27 baseline cells (Tables 2-4 × PID, PIDVFF, STW × Me, μe, σe): everything of the
    tables the posterior calibration (:mod:`ehakit.evidence`) fits; ESMOBC's are held out."""
    return [c for c in paper_cells() if c.controller in BASELINES]
