"""One flat set of controller settings and the factory every front end builds from."""

from dataclasses import dataclass, fields
import math

from uwr_control.base import Controller
from uwr_control.errors import ConfigError
from uwr_control.model import NominalModel, UncertaintyBounds
from uwr_control.npc import NPC, NPCConfig
from uwr_control.pi import PIConfig, PIController
from uwr_control.rnpc import BOUND_VARIANTS, RNPC, RNPCConfig
from uwr_control.smc import SlidingMode, SMCConfig
from uwr_msgs_json.parameters import check_ranges, setting

__all__ = ['CONTROLLERS', 'ControllerSettings', 'make_controller']

CONTROLLERS = ('rnpc', 'npc', 'smc', 'pi', 'nmpc', 'rnpc_ct')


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
    nmpc_steps: int = setting(20, 'shooting intervals over the horizon (nmpc)', 1, 1000)
    nmpc_weight_x: float = setting(1e6, 'position error weight [1/m^2] (nmpc)', 1e-9, 1e15)
    nmpc_weight_v: float = setting(1e3, 'velocity error weight [s^2/m^2] (nmpc)', 0.0, 1e15)
    nmpc_weight_a: float = setting(1.0, 'thrust acceleration weight [s^4/m^2] (nmpc)', 0.0,
                                   1e15)
    nmpc_max_iterations: int = setting(50, 'IPOPT iteration cap per solve (nmpc)', 1, 10_000)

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

    def uncertainty_bounds(self, model: NominalModel) -> UncertaintyBounds:
        """The bounds: from the ranges, each of beta and drift_gain overridable.

        rnpc_ct multiplies the mass ratio's beta by thrust_beta: then beta^-1 <= g_hat/g <=
        beta holds for the C_T variation too, which the paper's bounds leave out.
        """
        beta = self.beta if self.beta > 0.0 else None
        if self.controller == 'rnpc_ct':
            beta = (beta or math.sqrt(self.mass_max / self.mass_min)) * self.thrust_beta(model)
        bounds = UncertaintyBounds.from_ranges(self.mass_max, self.mass_min, self.drag_max,
                                               model.parameters, beta)
        if self.drift_gain >= 0.0:
            return UncertaintyBounds(bounds.beta, self.drift_gain)
        return bounds


def make_controller(settings: ControllerSettings,
                    model: NominalModel = NominalModel()) -> Controller:
    """Build the controller settings.controller names, validating every setting it uses."""
    name = settings.controller
    if name == 'pi':
        return PIController(PIConfig(settings.position_gain, settings.velocity_gain,
                                     settings.integral_gain), model)
    bounds = settings.uncertainty_bounds(model)
    if name == 'smc':
        return SlidingMode(SMCConfig(settings.smc_lambda, settings.eta, settings.phi, bounds),
                           model)
    if name == 'nmpc':
        from uwr_control.nmpc import NMPC, NMPCConfig
        return NMPC(NMPCConfig(settings.nmpc_horizon, settings.nmpc_steps,
                               settings.nmpc_weight_x, settings.nmpc_weight_v,
                               settings.nmpc_weight_a, settings.nmpc_max_iterations), model)
    npc = NPCConfig(settings.h, settings.lam)
    if name == 'npc':
        return NPC(npc, model)
    q = ((settings.q11, settings.q12), (settings.q12, settings.q22))
    controller = RNPC(RNPCConfig(npc, settings.s_lim, q, bounds, settings.bound), model)
    controller.name = name  # rnpc or rnpc_ct
    return controller
