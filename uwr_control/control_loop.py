"""The controller node's decisions without ROS, shared with the regression from bags.

Which reference a state sample uses, when the controller starts afresh, which controller a
parameter change swaps in, and the command: the node decodes and encodes around this, and
`uwr_regress` replays a bag through it, so both compute bit for bit the same commands.
"""

from dataclasses import dataclass, fields
import time
from typing import Mapping, NamedTuple, Optional, Tuple

from uwr_control.base import Controller, ControlOutput
from uwr_control.controllers import ControllerSettings, make_controller
from uwr_control.model import NominalModel
from uwr_control.reference_buffer import DUPLICATE, LATE, NEW, ReferenceBuffer
from uwr_control.rejoin import Rejoin
from uwr_control.trajectory import Reference
from uwr_msgs_json.codec import ReferenceWindow, StateSample
from uwr_msgs_json.parameters import INPUT_LIMIT, NOMINAL_PARAMETERS, VehicleParameters, setting

__all__ = ['ModelSettings', 'TimingSettings', 'CONTROLLER_PARAMETERS',
           'CONTROLLER_NODE_PARAMETERS', 'DEFAULT_STATE_TIMEOUT',
           'controller_from_values', 'Answer', 'ControlLoop']

DEFAULT_STATE_TIMEOUT = 0.1  # s


@dataclass(frozen=True)
class ModelSettings:
    """The controller's nominal model and input limit (uwr_controller_node's model_*
    parameters and input_limit); validated when the model is built."""

    model_mass_kg: float = setting(NOMINAL_PARAMETERS.mass_kg,
                                   'estimated total mass M_hat [kg]', 1e-3, 1e6)
    model_drag_coefficient: float = setting(NOMINAL_PARAMETERS.drag_coefficient,
                                            'estimated drag C_D_hat [N s^2/m^2]', 0.0, 1e6)
    model_thrust_forward: float = setting(NOMINAL_PARAMETERS.thrust_coefficient_forward,
                                          'estimated forward C_T_hat [N/(rad/s)^2]', 1e-9, 1.0)
    model_thrust_backward: float = setting(NOMINAL_PARAMETERS.thrust_coefficient_backward,
                                           'estimated backward C_T_hat [N/(rad/s)^2]', 1e-9,
                                           1.0)
    input_limit: float = setting(INPUT_LIMIT, 'limit of |Omega|Omega|| [rad^2/s^2]', 1.0,
                                 INPUT_LIMIT)

    def model(self) -> NominalModel:
        """The nominal model these settings give."""
        return NominalModel(VehicleParameters(
            self.model_mass_kg, self.model_drag_coefficient, self.model_thrust_forward,
            self.model_thrust_backward), self.input_limit)


@dataclass(frozen=True)
class TimingSettings:
    """When the controller node gives zero commands, and how often it checks."""

    state_timeout: float = setting(DEFAULT_STATE_TIMEOUT, 'a state older than this [s], or '
                                   'none for this long, gives 0', 1e-3, 3600.0)
    watchdog_period: float = setting(0.01, 'watchdog check period [s]', 1e-3, 10.0,
                                     read_only=True)
    rejoin_time: float = setting(5.0, 'after a re-arm, the time [s] the tracked reference '
                                 'takes to blend from where the robot is back into the path',
                                 0.01, 600.0)


#: The parameters that define the controller (a change of any builds it anew).
CONTROLLER_PARAMETERS = (*ControllerSettings.names(), *(f.name for f in fields(ModelSettings)))
#: Every parameter uwr_controller_node declares (rclpy's own aside).
CONTROLLER_NODE_PARAMETERS = (*CONTROLLER_PARAMETERS, *(f.name for f in fields(TimingSettings)),
                              'realtime_priority')


def controller_from_values(values: Mapping[str, object]) -> Controller:
    """The controller that uwr_controller_node parameters (name -> value) describe.

    Missing names take their defaults; a bad value raises ConfigError (a ValueError).
    """
    def pick(settings_type: type):
        names = {f.name for f in fields(settings_type)}
        return settings_type(**{k: v for k, v in values.items() if k in names})
    return make_controller(pick(ControllerSettings), pick(ModelSettings).model())


class Answer(NamedTuple):
    """A state sample answered: the reference used and the controller's output."""

    sample: StateSample
    reference: Reference
    output: ControlOutput
    compute_time_s: float


class ControlLoop:
    """One pending state sample, the reference buffer, and the controller that answers."""

    def __init__(self, controller: Controller,
                 state_timeout: float = DEFAULT_STATE_TIMEOUT,
                 rejoin_time: float = 5.0) -> None:
        """Answer with controller; a gap over state_timeout [s] between samples resets it;
        after rearm() the reference blends back into the path over rejoin_time [s]."""
        self.controller = controller
        self.rejoin = Rejoin(rejoin_time)
        self.state_timeout = state_timeout
        self.references = ReferenceBuffer()
        self.pending: Optional[StateSample] = None
        self.last_stamp_ns: Optional[int] = None  # of the last sample answered
        self.newest_stamp_ns: Optional[int] = None  # of the newest sample admitted
        self.gap_resets = 0  # controller resets after a gap (lost states, time jumped ahead)
        self._next_controller: Optional[Controller] = None

    def reset(self) -> None:
        """Start afresh (time went backwards): no references, no pending or last sample."""
        self.references = ReferenceBuffer()
        self.pending = None
        self.last_stamp_ns = None
        self.newest_stamp_ns = None
        self.controller.reset()

    def rearm(self) -> None:
        """Armed again after a disarm: the controller starts afresh and the next sample
        anchors the way back to the path (no step toward a path that ran on)."""
        self.controller.reset()
        self.rejoin.start()

    def admit(self, stamp_ns: int) -> str:
        """Order a state sample against the newest admitted: NEW (now the newest), DUPLICATE
        (its stamp again) or LATE (older); fresh or stale, what it is in order is known."""
        newest = self.newest_stamp_ns
        if newest is not None and stamp_ns == newest:
            return DUPLICATE
        if newest is not None and stamp_ns < newest:
            return LATE
        self.newest_stamp_ns = stamp_ns
        return NEW

    def replace_controller(self, controller: Controller) -> None:
        """Answer with controller from the next sample on."""
        self._next_controller = controller

    def add_reference(self, window: ReferenceWindow) -> Tuple[str, Optional[Answer]]:
        """Keep a reference message; (what the buffer found it to be, see ReferenceBuffer.add;
        the answer to the pending sample if it was waiting for it)."""
        kind = self.references.add(window)
        return kind, self.try_answer()

    def offer(self, sample: StateSample) -> Optional[Answer]:
        """Make sample the pending one and answer it if its reference is here."""
        self.pending = sample
        return self.try_answer()

    def try_answer(self) -> Optional[Answer]:
        """Answer the pending sample, or None while its reference is missing."""
        sample = self.pending
        if sample is None:
            return None
        reference = self.references.lookup(sample.stamp_ns)
        if reference is None:
            return None
        self.pending = None
        if self._next_controller is not None:
            self.controller, self._next_controller = self._next_controller, None
        if (self.last_stamp_ns is not None
                and sample.stamp_ns - self.last_stamp_ns > self.state_timeout * 1e9):
            self.controller.reset()  # a gap in the data: integrators start afresh
            self.gap_resets += 1
        t = sample.stamp_ns * 1e-9
        if self.rejoin.active:
            reference = self.rejoin.apply(t, sample.x, sample.xdot, reference)
        started = time.perf_counter()
        output = self.controller.compute(t, sample.x, sample.xdot, reference)
        elapsed = time.perf_counter() - started
        self.last_stamp_ns = sample.stamp_ns
        return Answer(sample, reference, output, elapsed)
