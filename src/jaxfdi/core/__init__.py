"""The paper's model, one equation group per module: arm kinematics, faults, joint servos, PI control, sensors, the model-following observer and the detector."""

from jaxfdi.core.arm import DEFAULT_LENGTHS, Arm, absolute_angles, forward_kinematics, jacobian, joint_positions, tip_and_jacobian
from jaxfdi.core.control import PIGains, minimum_jerk, pi_control, quintic_move
from jaxfdi.core.detection import DetectorSettings, DetectorState, detector_init, detector_update, excitation, summarize
from jaxfdi.core.faults import Lock, all_fault_matrices, blocked_command, fault_code, fault_label, fault_matrix, validate_lock
from jaxfdi.core.observer import ObserverGains, loop_matrix, observer_output, residual_integral, spectral_radius
from jaxfdi.core.plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU, JointModel, lti_joints, model_step, plant_step, servo_matrices, servo_zoh, split, zoh
from jaxfdi.core.sensors import ENCODER_CHANNELS, GRIPPER_CHANNELS, mix32, normals, stream_key
