"""Stability analysis: Theorem 1, the boundary-layer ESMO, the linearised sampled loop.

    from ehakit.analysis import analyze
    report = analyze(ek.make_controller("esmobc"), ek.load_rig("air-friction-rig"))
    print(report.to_markdown())

Names are imported lazily (so ``ehakit.analysis.cli`` can be registered with the CLI
without loading numba). docs/analysis.md says what every number means.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

if TYPE_CHECKING:
    from ehakit.analysis.boundary_layer import BoundaryLayerReport as BoundaryLayerReport
    from ehakit.analysis.boundary_layer import Slopes as Slopes
    from ehakit.analysis.boundary_layer import boundary_layer_report as boundary_layer_report
    from ehakit.analysis.boundary_layer import continuous_poles as continuous_poles
    from ehakit.analysis.boundary_layer import discrete_poles as discrete_poles
    from ehakit.analysis.boundary_layer import error_matrix as error_matrix
    from ehakit.analysis.boundary_layer import max_stable_sample_time as max_stable_sample_time
    from ehakit.analysis.boundary_layer import model_slopes as model_slopes
    from ehakit.analysis.boundary_layer import stable_L_interval as stable_L_interval
    from ehakit.analysis.envelope import DisturbanceBounds as DisturbanceBounds
    from ehakit.analysis.envelope import Envelope as Envelope
    from ehakit.analysis.envelope import disturbance_bounds as disturbance_bounds
    from ehakit.analysis.linearize import Linearization as Linearization
    from ehakit.analysis.linearize import Margins as Margins
    from ehakit.analysis.linearize import jacobian as jacobian
    from ehakit.analysis.linearize import linearize_at as linearize_at
    from ehakit.analysis.linearize import margins as margins
    from ehakit.analysis.loop import LoopMap as LoopMap
    from ehakit.analysis.loop import LoopState as LoopState
    from ehakit.analysis.operating import OperatingPoint as OperatingPoint
    from ehakit.analysis.operating import SampleTimeSweep as SampleTimeSweep
    from ehakit.analysis.operating import SpeedScan as SpeedScan
    from ehakit.analysis.operating import reference_points as reference_points
    from ehakit.analysis.operating import sample_time_sweep as sample_time_sweep
    from ehakit.analysis.operating import simulated_points as simulated_points
    from ehakit.analysis.operating import sliding_point as sliding_point
    from ehakit.analysis.operating import speed_scan as speed_scan
    from ehakit.analysis.report import AnalysisReport as AnalysisReport
    from ehakit.analysis.report import analyze as analyze
    from ehakit.analysis.theorem1 import Lipschitz as Lipschitz
    from ehakit.analysis.theorem1 import Theorem1 as Theorem1
    from ehakit.analysis.theorem1 import lipschitz_constants as lipschitz_constants
    from ehakit.analysis.theorem1 import lyapunov_p as lyapunov_p
    from ehakit.analysis.theorem1 import optimal_q_scale as optimal_q_scale
    from ehakit.analysis.theorem1 import theorem1_bounds as theorem1_bounds
    from ehakit.analysis.theorem2 import Theorem2Rate as Theorem2Rate
    from ehakit.analysis.theorem2 import theorem2_rate as theorem2_rate

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
