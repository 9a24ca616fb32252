"""The record of one run: time series, metadata, indexes, table and plot."""

from __future__ import annotations

import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ehakit import __version__, jsonio
from ehakit.control.base import Controller
from ehakit.metrics import all_indexes
from ehakit.params.rig import Rig
from ehakit.scenario import Scenario
from ehakit.sim.kernel import COL, FULL_COLUMNS

UNITS = {
    "t": "s",
    "ref": "rad",
    "ref_rate": "rad/s",
    "theta": "rad",
    "omega": "rad/s",
    "p1": "Pa abs",
    "p2": "Pa abs",
    "pump_speed": "rad/s",
    "y": "rad",
    "u": "rad/s",
    "u_drive": "rad/s",
    "xh1": "rad",
    "xh2": "rad/s",
    "xh3": "rad/s²",
    "xhe": "rad/s³",
    "v_inj": "rad/s",
    "x3": "rad/s²",
    "d1": "rad/s²",
    "d2": "rad/s³",
    "qv3": "m³/s",
    "qv4": "m³/s",
    "qv5": "m³/s",
    "qv6": "m³/s",
}


@dataclass(frozen=True)
class RunResult:
    """One simulated run.

    ``log`` has one row per controller sample and the columns of
    :data:`ehakit.sim.kernel.FULL_COLUMNS` (units in :data:`UNITS`). ``x3`` is the true
    Da·PL/Ja and ``d1``/``d2`` the true lumped disturbances of eq. (6), both computed with
    the controller's nominal Da and Ja; the ESMO's ``xh3`` tracks ``x3 + d1``.
    """

    log: np.ndarray
    controller: Controller
    scenario: Scenario
    rig: Rig
    seed: int | None
    eval_start: int
    u_limit: float
    version: str = field(default=__version__)

    def __getitem__(self, name: str) -> np.ndarray:
        """A column by name, e.g. ``result["theta"]``."""
        return self.log[:, COL[name]]

    @property
    def time(self) -> np.ndarray:
        """Sample times [s]."""
        return self["t"]

    @property
    def error(self) -> np.ndarray:
        """Tracking error e1 = theta - x1d [rad] (true angle, as the paper's encoder sees it)."""
        return self["theta"] - self["ref"]

    def metrics(self) -> dict[str, float]:
        """Indexes over the evaluation window: Me, mu_e, sigma_e, RMSE [deg], effort [rad/s]."""
        w = slice(self.eval_start, None)
        values = all_indexes(self.error[w], self["u"][w], self["u_drive"][w], self.u_limit)
        return {k: float(v) for k, v in values.items()}

    def metadata(self) -> dict:
        """Parameters, seed and version: enough to re-run this result."""
        return {
            "version": self.version,
            "seed": self.seed,
            "controller": self.controller.to_dict(),
            "scenario": self.scenario.name,
            "rig": self.rig.to_dict(),
        }

    def to_pandas(self):
        """The log as a ``pandas.DataFrame`` indexed by time, with metadata in ``.attrs``."""
        import pandas as pd

        frame = pd.DataFrame(self.log, columns=list(FULL_COLUMNS)).set_index("t")
        frame.attrs.update(self.metadata())
        return frame

    def to_csv(self, path: str | Path) -> None:
        """Write the log as CSV with a units header row. Columns a controller does not
        have (the estimate of an observer it runs without) are left empty, not NaN."""
        header = ",".join(f"{c} [{UNITS[c]}]" for c in FULL_COLUMNS)
        buffer = io.StringIO()
        np.savetxt(buffer, self.log, delimiter=",", header=header, comments="", fmt="%.9g")
        from ehakit.outdir import write_text

        write_text(path, re.sub(r"(?<=,)nan(?=,|\n)", "", buffer.getvalue()))

    def to_parquet(self, path: str | Path) -> None:
        """Write the log as Parquet (pyarrow): the CSV's column names ("theta [rad]"), full
        float64 precision, and :meth:`metadata` as JSON under the schema key ``ehakit``.

        Byte-stream-split + zstd: 5.4 MB for a 40-s run against 11.3 MB of CSV (measured).
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        from ehakit.outdir import atomic_path

        names = [f"{c} [{UNITS[c]}]" for c in FULL_COLUMNS]
        # NaN (the estimate of an observer the controller runs without) becomes null.
        table = pa.table(
            {n: pa.array(self.log[:, i], from_pandas=True) for i, n in enumerate(names)}
        )
        table = table.replace_schema_metadata({"ehakit": jsonio.dumps(self.metadata())})
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp, compression="zstd", compression_level=9,
                           use_dictionary=False, use_byte_stream_split=True)  # fmt: skip

    def plot(self, ax=None):
        """Plot reference and angle (deg) over time; returns the matplotlib Axes."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(7, 3))
        ax.plot(self.time, np.degrees(self["ref"]), "k--", lw=1, label="reference")
        ax.plot(self.time, np.degrees(self["theta"]), lw=1, label=self.controller.name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("angle [deg]")
        ax.set_title(f"{self.scenario.name}: {self.controller.name}")
        ax.legend(loc="best")
        return ax
