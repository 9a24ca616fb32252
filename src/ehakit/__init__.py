"""ehakit: precise motion control of electro-hydrostatic actuators.

The public API is imported lazily, so ``ehakit --help`` answers without loading numba::

    import ehakit as ek
    result = ek.simulate(ek.make_controller("esmobc"), "slow-light")
    print(result.metrics())
"""

from __future__ import annotations

from ehakit._lazy import lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "CONTROLLERS": "ehakit.control",
    "ESMOBC": "ehakit.control",
    "PID": "ehakit.control",
    "PIDVFF": "ehakit.control",
    "STW": "ehakit.control",
    "Controller": "ehakit.control",
    "ControllerState": "ehakit.control",
    "PluginError": "ehakit.control",
    "make_controller": "ehakit.control",
    "register_controller": "ehakit.control",
    "register_observer": "ehakit.control",
    "ESMO": "ehakit.observers",
    "Observer": "ehakit.observers",
    "PythonController": "ehakit.control",
    "spec": "ehakit.params.spec",
    "INDEXES": "ehakit.metrics",
    "all_indexes": "ehakit.metrics",
    "ModelParams": "ehakit.params",
    "ParameterError": "ehakit.params",
    "PlantParams": "ehakit.params",
    "Rig": "ehakit.params",
    "SensorParams": "ehakit.params",
    "TimingParams": "ehakit.params",
    "load_rig": "ehakit.params",
    "Scenario": "ehakit.scenario",
    "load_scenario": "ehakit.scenario",
    "scenario_names": "ehakit.scenario",
    "RunResult": "ehakit.result",
    "SimulationError": "ehakit.sim",
    "simulate": "ehakit.sim",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS, extra=("__version__",))
