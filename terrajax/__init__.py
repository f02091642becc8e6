"""terrajax: differentiable terramechanics of planetary rovers on loose, sloped soil.

The model of Inotsume et al. (J. Field Robotics 2013), specified in MODEL.md. SI units and
radians throughout.
"""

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

__version__ = "0.1.0"
from ._equilibrium import RESULT_CODES as RESULT_CODES
from ._equilibrium import Equilibrium as Equilibrium
from ._equilibrium import solve_equilibrium as solve_equilibrium
from ._fit import FitResult as FitResult
from ._fit import fit as fit
from ._logs import Campaign as Campaign
from ._logs import LogError as LogError
from ._logs import RunSlip as RunSlip
from ._logs import read_campaign as read_campaign
from ._logs import read_log as read_log
from ._params import Rover as Rover
from ._sweep import Sweep as Sweep
from ._sweep import solve_conditions as solve_conditions
from ._sweep import sweep as sweep
from ._wheel import sinkage_for_load as sinkage_for_load
