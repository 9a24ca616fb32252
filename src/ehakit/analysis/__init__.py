"""Stability analysis: Theorem 1, the boundary-layer ESMO, the linearised sampled loop.

    from ehakit.analysis import analyze
    report = analyze(ek.make_controller("esmobc"), ek.load_rig("air-friction-rig"))
    print(report.to_markdown())

Names are imported lazily (so ``ehakit.analysis.cli`` can be registered with the CLI
without loading numba). docs/analysis.md says what every number means.
"""

from __future__ import annotations

from ehakit._lazy import lazy_exports

_EXPORTS = {
    "BoundaryLayerReport": "boundary_layer",
    "Slopes": "boundary_layer",
    "boundary_layer_report": "boundary_layer",
    "continuous_poles": "boundary_layer",
    "discrete_poles": "boundary_layer",
    "error_matrix": "boundary_layer",
    "max_stable_sample_time": "boundary_layer",
    "model_slopes": "boundary_layer",
    "stable_L_interval": "boundary_layer",
    "DisturbanceBounds": "envelope",
    "Envelope": "envelope",
    "disturbance_bounds": "envelope",
    "Linearization": "linearize",
    "Margins": "linearize",
    "jacobian": "linearize",
    "linearize_at": "linearize",
    "margins": "linearize",
    "LoopMap": "loop",
    "LoopState": "loop",
    "OperatingPoint": "operating",
    "SampleTimeSweep": "operating",
    "SpeedScan": "operating",
    "reference_points": "operating",
    "sample_time_sweep": "operating",
    "simulated_points": "operating",
    "sliding_point": "operating",
    "speed_scan": "operating",
    "AnalysisReport": "report",
    "analyze": "report",
    "Lipschitz": "theorem1",
    "Theorem1": "theorem1",
    "lipschitz_constants": "theorem1",
    "lyapunov_p": "theorem1",
    "optimal_q_scale": "theorem1",
    "theorem1_bounds": "theorem1",
    "Theorem2Rate": "theorem2",
    "theorem2_rate": "theorem2",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS)
