"""One flat set of controller settings and the factory every front end builds from."""

from dataclasses import dataclass, fields

from uwr_control.base import Controller
from uwr_control.errors import ConfigError
from uwr_control.model import NominalModel, UncertaintyBounds
from uwr_control.npc import NPC, NPCConfig
from uwr_control.pi import PIConfig, PIController
from uwr_control.rnpc import BOUND_VARIANTS, RNPC, RNPCConfig
from uwr_control.smc import SlidingMode, SMCConfig
from uwr_sim.parameters import check_ranges, setting

__all__ = ['CONTROLLERS', 'ControllerSettings', 'make_controller']

CONTROLLERS = ('rnpc', 'npc', 'smc', 'pi')


@dataclass(frozen=True)
class ControllerSettings:
    """Every tunable of the four controllers, flat, in SI units."""

    controller: str = setting('rnpc', 'controller: rnpc | npc | smc | pi')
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

    def __post_init__(self) -> None:
        """Reject an unknown controller or bound name and any value outside its range."""
        check_ranges(self, ConfigError)
        if self.controller not in CONTROLLERS:
            raise ConfigError(f'controller must be one of {", ".join(CONTROLLERS)}, '
                              f'got {self.controller!r}')
        if self.bound not in BOUND_VARIANTS:
            raise ConfigError(f'bound must be one of {", ".join(BOUND_VARIANTS)}, '
                              f'got {self.bound!r}')

    @classmethod
    def names(cls) -> tuple:
        """The setting names, in declaration order."""
        return tuple(f.name for f in fields(cls))

    def uncertainty_bounds(self, model: NominalModel) -> UncertaintyBounds:
        """The bounds: from the ranges, each of beta and drift_gain overridable."""
        bounds = UncertaintyBounds.from_ranges(self.mass_max, self.mass_min, self.drag_max,
                                               model.parameters,
                                               self.beta if self.beta > 0.0 else None)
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
    npc = NPCConfig(settings.h, settings.lam)
    if name == 'npc':
        return NPC(npc, model)
    q = ((settings.q11, settings.q12), (settings.q12, settings.q22))
    return RNPC(RNPCConfig(npc, settings.s_lim, q, bounds, settings.bound), model)
