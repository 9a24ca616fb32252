"""ehakit: precise motion control of electro-hydrostatic actuators.

``ehakit.__all__`` is the public API: every name in it is documented in the API reference
and kept stable; underscore names and the modules' internals may change without notice.
The public subpackages (``ehakit.study``, ``ehakit.tuning``, ``ehakit.analysis``,
``ehakit.calibration``, ``ehakit.ident``, ``ehakit.runtime``, ``ehakit.envs``,
``ehakit.params``, ``ehakit.evidence``) each say what is public in their own ``__all__``.

The public API is imported lazily, so ``ehakit --help`` answers without loading numba::

    import ehakit as ek
    result = ek.simulate(ek.make_controller("esmobc"), "slow-light")
    print(result.metrics())
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

__version__ = "0.1.0"

if TYPE_CHECKING:
    from ehakit.control import CONTROLLERS as CONTROLLERS
    from ehakit.control import ESMOBC as ESMOBC
    from ehakit.control import PID as PID
    from ehakit.control import PIDVFF as PIDVFF
    from ehakit.control import STW as STW
    from ehakit.control import Controller as Controller
    from ehakit.control import ControllerState as ControllerState
    from ehakit.control import PluginError as PluginError
    from ehakit.control import PythonController as PythonController
    from ehakit.control import make_controller as make_controller
    from ehakit.control import register_controller as register_controller
    from ehakit.control import register_observer as register_observer
    from ehakit.metrics import INDEXES as INDEXES
    from ehakit.metrics import all_indexes as all_indexes
    from ehakit.observers import ESMO as ESMO
    from ehakit.observers import Observer as Observer
    from ehakit.params import ModelParams as ModelParams
    from ehakit.params import ParameterError as ParameterError
    from ehakit.params import PlantParams as PlantParams
    from ehakit.params import Rig as Rig
    from ehakit.params import SensorParams as SensorParams
    from ehakit.params import TimingParams as TimingParams
    from ehakit.params import load_rig as load_rig
    from ehakit.params.search import Gain as Gain
    from ehakit.params.spec import spec as spec
    from ehakit.result import RunResult as RunResult
    from ehakit.scenario import Scenario as Scenario
    from ehakit.scenario import load_scenario as load_scenario
    from ehakit.scenario import scenario_names as scenario_names
    from ehakit.sim.batch import BatchResult as BatchResult
    from ehakit.sim.batch import RunSpec as RunSpec
    from ehakit.sim.batch import simulate_batch as simulate_batch
    from ehakit.sim.run import SimulationError as SimulationError
    from ehakit.sim.run import simulate as simulate

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__, extra=("__version__",))
