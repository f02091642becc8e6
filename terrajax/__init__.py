"""terrajax: differentiable terramechanics of planetary rovers on loose, sloped soil.

The model of Inotsume et al. (J. Field Robotics 2013), specified in docs/model.md. SI units and
radians throughout.
"""

from ._errors import InputError as InputError
from ._params import Soil as Soil
from ._params import Wheel as Wheel
from ._quadrature import Quadrature as Quadrature
from ._sidewall import VALIDITY_LIMIT as VALIDITY_LIMIT
from ._sidewall import wall_resistance as wall_resistance
from ._wheel import ContactForces as ContactForces
from ._wheel import StressField as StressField
from ._wheel import bottom_forces as bottom_forces
from ._wheel import contact_forces as contact_forces
from ._wheel import sidewall_forces as sidewall_forces
from ._wheel import stress_field as stress_field
from ._wheel import wheel_forces as wheel_forces

try:  # one version source: the installed package's metadata (pyproject.toml)
    from importlib.metadata import PackageNotFoundError as _NotInstalled
    from importlib.metadata import version as _version

    __version__ = _version("terrajax")
except _NotInstalled:  # a source tree on sys.path without an install
    __version__ = "0+unknown"
from ._control import CombinedState as CombinedState
from ._control import Command as Command
from ._control import Measurement as Measurement
from ._control import RollState as RollState
from ._control import YawState as YawState
from ._control import combine as combine
from ._control import open_loop as open_loop
from ._control import roll_controller as roll_controller
from ._control import steering_geometry as steering_geometry
from ._control import table5_controllers as table5_controllers
from ._control import yaw_controller as yaw_controller
from ._design import CampaignPlan as CampaignPlan
from ._design import Design as Design
from ._design import DesignCheck as DesignCheck
from ._design import ReferenceCampaign as ReferenceCampaign
from ._design import candidate_conditions as candidate_conditions
from ._design import candidate_grid as candidate_grid
from ._design import check_design as check_design
from ._design import design_experiment as design_experiment
from ._design import plan_campaign as plan_campaign
from ._design import reference_campaign as reference_campaign
from ._distributed import distributed_initialize as distributed_initialize
from ._equilibrium import RESULT_CODES as RESULT_CODES
from ._equilibrium import Equilibrium as Equilibrium
from ._equilibrium import solve_equilibrium as solve_equilibrium
from ._fit import LBFGS as LBFGS
from ._fit import MISFIT_P_VALUE as MISFIT_P_VALUE
from ._fit import FitDiagnostics as FitDiagnostics
from ._fit import FitResult as FitResult
from ._fit import LevenbergMarquardt as LevenbergMarquardt
from ._fit import RoverPredictions as RoverPredictions
from ._fit import TestbedPredictions as TestbedPredictions
from ._fit import fit as fit
from ._fusion import fast_compilation as fast_compilation
from ._logs import Campaign as Campaign
from ._logs import LogError as LogError
from ._logs import RunSlip as RunSlip
from ._logs import read_campaign as read_campaign
from ._logs import read_log as read_log
from ._optimize import ROLL_STRATEGIES as ROLL_STRATEGIES
from ._optimize import CostWeights as CostWeights
from ._optimize import RollOptimum as RollOptimum
from ._optimize import configured_rover as configured_rover
from ._optimize import evaluate_roll as evaluate_roll
from ._optimize import optimal_roll as optimal_roll
from ._optimize import roll_cost as roll_cost
from ._optimize import roll_strategies as roll_strategies
from ._optimize import rollover_risk as rollover_risk
from ._outliers import Outlier as Outlier
from ._outliers import find_outliers as find_outliers
from ._outliers import without_outliers as without_outliers
from ._params import FITTABLE as FITTABLE
from ._params import SOIL_FIELDS as SOIL_FIELDS
from ._params import Rover as Rover
from ._params import SoilField as SoilField
from ._progress import ProgressBar as ProgressBar
from ._results import EQUILIBRIUM_RESULTS as EQUILIBRIUM_RESULTS
from ._results import FIT_RESULTS as FIT_RESULTS
from ._results import ROLLOUT_STATUS as ROLLOUT_STATUS
from ._results import Outcomes as Outcomes
from ._rollout import STATUS_CODES as STATUS_CODES
from ._rollout import Pose as Pose
from ._rollout import Trajectory as Trajectory
from ._rollout import downhill_deviation as downhill_deviation
from ._rollout import rollout as rollout
from ._rollout import traverse as traverse
from ._sweep import PAYLOAD_KG as PAYLOAD_KG
from ._sweep import Sweep as Sweep
from ._sweep import lateral_loads as lateral_loads
from ._sweep import roll_grid as roll_grid
from ._sweep import solve_conditions as solve_conditions
from ._sweep import sweep as sweep
from ._sweep import sweep_panels as sweep_panels
from ._tables import read_table as read_table
from ._terrain import Terrain as Terrain
from ._terrain import dune as dune
from ._terrain import dune_soils as dune_soils
from ._terrain import dunes as dunes
from ._testbed import TestbedCampaign as TestbedCampaign
from ._testbed import TestbedRun as TestbedRun
from ._testbed import read_testbed as read_testbed
from ._testbed import read_testbed_log as read_testbed_log
from ._tuning import GAIN_NAMES as GAIN_NAMES
from ._tuning import TABLE5_GAINS as TABLE5_GAINS
from ._tuning import TuningResult as TuningResult
from ._tuning import gains_controller as gains_controller
from ._tuning import tune_gains as tune_gains
from ._wheel import sinkage_for_load as sinkage_for_load
