"""One flat set of controller settings, and the registry every front end builds from.

Adding a controller: its module (the scalar law, and beside it a batch_law over arrays if
the Monte Carlo should run it), its settings fields below, and one Registration.
"""

from dataclasses import dataclass, fields
import math
from typing import Callable, Dict

from uwr_control.base import Controller
from uwr_control.errors import ConfigError
from uwr_control.model import NominalModel, UncertaintyBounds
from uwr_control.npc import NPC, NPCConfig
from uwr_control.pi import PIConfig, PIController
from uwr_control.rnpc import BOUND_VARIANTS, RNPC, RNPCConfig
from uwr_control.smc import SlidingMode, SMCConfig
from uwr_msgs_json.parameters import check_ranges, setting

__all__ = ['Registration', 'REGISTRY', 'CONTROLLERS', 'BATCH_CONTROLLERS', 'ControllerSettings',
           'make_controller']


@dataclass(frozen=True)
class ControllerSettings:
    """Every tunable of the four controllers, flat, in SI units."""

    controller: str = setting('rnpc', 'controller: rnpc | npc | smc | pi | nmpc | rnpc_ct '
                              '(RNPC whose beta also covers the C_T ranges)')
    h: float = setting(1.0, 'prediction interval h [s] (npc, rnpc)', 1e-3, 100.0)
    lam: float = setting(0.0, 'control weight lambda of the cost J, eq. (8) (npc, rnpc)',
                         0.0, 1e12)
    s_lim: float = setting(1e-4, 'boundary layer s_lim of s = e^T P b, b = [0, 1] (rnpc)',
                           1e-12, 1e3)
    bound: str = setting('paper', 'mismatch bound of eq. (24): paper (1 - 1/beta) | '
                         'rigorous (beta - 1) (rnpc)')
    q11: float = setting(1.0, 'Lyapunov weight Q[0][0] (rnpc)', 1e-9, 1e9)
    q12: float = setting(0.0, 'Lyapunov weight Q[0][1] = Q[1][0] (rnpc)', -1e9, 1e9)
    q22: float = setting(1.0, 'Lyapunov weight Q[1][1] (rnpc)', 1e-9, 1e9)
    mass_max: float = setting(120.0, 'upper bound of the total mass M_max [kg] (rnpc, smc)',
                              1e-3, 1e6)
    mass_min: float = setting(50.0, 'lower bound of the total mass M_min [kg] (rnpc, smc)',
                              1e-3, 1e6)
    drag_max: float = setting(40.0, 'upper bound of the drag C_D,max [N s^2/m^2] (rnpc, smc)',
                              0.0, 1e6)
    beta: float = setting(0.0, 'gain-ratio bound beta; 0 derives sqrt(M_max/M_min)',
                          0.0, 1e6)
    drift_gain: float = setting(-1.0, 'F / xdot^2 [1/m]; < 0 derives '
                                '|beta C_D,max - C_D_hat| / M_hat', -1.0, 1e6)
    smc_lambda: float = setting(2.0, 'sliding surface slope lambda [1/s] (smc)', 1e-3, 1e3)
    eta: float = setting(0.1, 'reaching margin eta [m/s^2] (smc)', 0.0, 1e3)
    phi: float = setting(0.05, 'boundary layer phi [m/s] (smc)', 1e-9, 1e3)
    position_gain: float = setting(1.4142, 'outer position gain k_x [1/s] (pi)', 0.0, 1e6)
    velocity_gain: float = setting(83_832.0, 'velocity gain k_p [rad^2/s^2 per m/s] (pi)',
                                   0.0, 1e12)
    integral_gain: float = setting(83_832.0, 'integral gain k_i [rad^2/s^2 per m] (pi)',
                                   0.0, 1e12)
    thrust_forward_min: float = setting(0.00117, 'lower bound of the forward C_T '
                                        '[N/(rad/s)^2] (rnpc_ct; eq. 29 range)', 1e-9, 1.0)
    thrust_forward_max: float = setting(0.00217, 'upper bound of the forward C_T (rnpc_ct)',
                                        1e-9, 1.0)
    thrust_backward_min: float = setting(0.00243, 'lower bound of the backward C_T (rnpc_ct)',
                                         1e-9, 1.0)
    thrust_backward_max: float = setting(0.00343, 'upper bound of the backward C_T (rnpc_ct)',
                                         1e-9, 1.0)
    nmpc_horizon: float = setting(1.0, 'prediction horizon [s] (nmpc)', 1e-3, 100.0)
    nmpc_steps: int = setting(20, 'shooting intervals over the horizon (nmpc)', 1, 200)
    nmpc_weight_x: float = setting(1e6, 'position error weight [1/m^2] (nmpc)', 1e-9, 1e15)
    nmpc_weight_v: float = setting(1e3, 'velocity error weight [s^2/m^2] (nmpc)', 0.0, 1e15)
    nmpc_weight_a: float = setting(1.0, 'thrust acceleration weight [s^4/m^2] (nmpc)', 0.0,
                                   1e15)
    nmpc_max_iterations: int = setting(50, 'IPOPT iteration cap per solve (nmpc)', 1, 500)
    nmpc_max_solve_time: float = setting(0.1, 'wall-time budget of one solve [s] (nmpc): a '
                                         'solve that runs out commands 0 for its step',
                                         1e-3, 1.0)

    def __post_init__(self) -> None:
        """Reject an unknown controller or bound name and any value outside its range."""
        check_ranges(self, ConfigError)
        if self.controller not in CONTROLLERS:
            raise ConfigError(f'controller must be one of {", ".join(CONTROLLERS)}, '
                              f'got {self.controller!r}')
        for low, high in (('thrust_forward_min', 'thrust_forward_max'),
                          ('thrust_backward_min', 'thrust_backward_max')):
            if getattr(self, low) > getattr(self, high):
                raise ConfigError(f'{low} must be <= {high}, got {getattr(self, low)!r} > '
                                  f'{getattr(self, high)!r}')
        if self.bound not in BOUND_VARIANTS:
            raise ConfigError(f'bound must be one of {", ".join(BOUND_VARIANTS)}, '
                              f'got {self.bound!r}')

    @classmethod
    def names(cls) -> tuple:
        """The setting names, in declaration order."""
        return tuple(f.name for f in fields(cls))

    def thrust_beta(self, model: NominalModel) -> float:
        """beta_C: the worst ratio C_T_hat / C_T (or its inverse) over both C_T ranges."""
        nominal = model.parameters
        return max(max(estimate / low, high / estimate) for estimate, low, high in (
            (nominal.thrust_coefficient_forward, self.thrust_forward_min,
             self.thrust_forward_max),
            (nominal.thrust_coefficient_backward, self.thrust_backward_min,
             self.thrust_backward_max)))

    def uncertainty_bounds(self, model: NominalModel,
                           cover_thrust: bool = False) -> UncertaintyBounds:
        """The bounds: from the ranges, each of beta and drift_gain overridable.

        cover_thrust (rnpc_ct) multiplies the mass ratio's beta by thrust_beta: then
        beta^-1 <= g_hat/g <= beta holds for the C_T variation too, which the paper's bounds
        leave out.
        """
        beta = self.beta if self.beta > 0.0 else None
        if cover_thrust:
            beta = (beta or math.sqrt(self.mass_max / self.mass_min)) * self.thrust_beta(model)
        bounds = UncertaintyBounds.from_ranges(self.mass_max, self.mass_min, self.drag_max,
                                               model.parameters, beta)
        if self.drift_gain >= 0.0:
            return UncertaintyBounds(bounds.beta, self.drift_gain)
        return bounds


@dataclass(frozen=True)
class Registration:
    """A controller the settings can name: how to build it, whether it has a batch law."""

    name: str
    build: Callable[['ControllerSettings', NominalModel], Controller]
    batch: bool = False  # the built controller has batch_law(runs) (Monte Carlo on arrays)


def _npc_config(settings: 'ControllerSettings') -> NPCConfig:
    return NPCConfig(settings.h, settings.lam)


def _rnpc(settings: 'ControllerSettings', model: NominalModel, name: str = 'rnpc') -> RNPC:
    q = ((settings.q11, settings.q12), (settings.q12, settings.q22))
    bounds = settings.uncertainty_bounds(model, cover_thrust=name == 'rnpc_ct')
    return RNPC(RNPCConfig(_npc_config(settings), settings.s_lim, q, bounds, settings.bound),
                model, name)


def _nmpc(settings: 'ControllerSettings', model: NominalModel) -> Controller:
    from uwr_control.nmpc import NMPC, NMPCConfig  # CasADi is imported only for NMPC
    return NMPC(NMPCConfig(settings.nmpc_horizon, settings.nmpc_steps, settings.nmpc_weight_x,
                           settings.nmpc_weight_v, settings.nmpc_weight_a,
                           settings.nmpc_max_iterations, settings.nmpc_max_solve_time), model)


#: Every controller, in the order CLIs list them.
REGISTRY: Dict[str, Registration] = {entry.name: entry for entry in (
    Registration('rnpc', _rnpc, batch=True),
    Registration('npc', lambda settings, model: NPC(_npc_config(settings), model), batch=True),
    Registration('smc', lambda settings, model: SlidingMode(
        SMCConfig(settings.smc_lambda, settings.eta, settings.phi,
                  settings.uncertainty_bounds(model)), model), batch=True),
    Registration('pi', lambda settings, model: PIController(
        PIConfig(settings.position_gain, settings.velocity_gain, settings.integral_gain),
        model), batch=True),
    Registration('nmpc', _nmpc),
    Registration('rnpc_ct', lambda settings, model: _rnpc(settings, model, 'rnpc_ct'),
                 batch=True),
)}
CONTROLLERS = tuple(REGISTRY)
BATCH_CONTROLLERS = tuple(name for name, entry in REGISTRY.items() if entry.batch)


def make_controller(settings: ControllerSettings,
                    model: NominalModel = NominalModel()) -> Controller:
    """Build the controller settings.controller names, validating every setting it uses."""
    return REGISTRY[settings.controller].build(settings, model)
