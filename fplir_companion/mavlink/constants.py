"""The one home of the MAVLink numbers the service uses.

Plain integers (not imported from pymavlink) so that the service's state machine and tests can
name them without loading a dialect; ``tests/unit/test_mavlink_codec.py`` checks each against
pymavlink's ``ardupilotmega`` dialect so they cannot drift.
"""

from __future__ import annotations

from typing import Final

# --- identities -------------------------------------------------------------------------------
MAV_COMP_ID_AUTOPILOT1: Final = 1
MAV_COMP_ID_ONBOARD_COMPUTER: Final = 191
MAV_COMP_ID_MISSIONPLANNER: Final = 190
MAV_TYPE_QUADROTOR: Final = 2
MAV_TYPE_GCS: Final = 6
MAV_TYPE_HEXAROTOR: Final = 13
MAV_TYPE_ONBOARD_CONTROLLER: Final = 18
MAV_AUTOPILOT_GENERIC: Final = 0
MAV_AUTOPILOT_ARDUPILOTMEGA: Final = 3
MAV_AUTOPILOT_INVALID: Final = 8
MAV_AUTOPILOT_PX4: Final = 12
MAV_STATE_ACTIVE: Final = 4
MAVLINK_VERSION: Final = 3

# --- HEARTBEAT base_mode flags ----------------------------------------------------------------
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final = 1
MAV_MODE_FLAG_GUIDED_ENABLED: Final = 8
MAV_MODE_FLAG_SAFETY_ARMED: Final = 128

# --- frames -----------------------------------------------------------------------------------
MAV_FRAME_LOCAL_NED: Final = 1

# --- SET_ATTITUDE_TARGET type_mask (ATTITUDE_TARGET_TYPEMASK): a set bit IGNORES -----------
ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE: Final = 0x01
ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE: Final = 0x02
ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE: Final = 0x04
ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE: Final = 0x40
ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE: Final = 0x80

# --- SET_POSITION_TARGET_LOCAL_NED type_mask (POSITION_TARGET_TYPEMASK): a set bit IGNORES ---
TYPEMASK_X_IGNORE: Final = 0x001
TYPEMASK_Y_IGNORE: Final = 0x002
TYPEMASK_Z_IGNORE: Final = 0x004
TYPEMASK_VX_IGNORE: Final = 0x008
TYPEMASK_VY_IGNORE: Final = 0x010
TYPEMASK_VZ_IGNORE: Final = 0x020
TYPEMASK_AX_IGNORE: Final = 0x040
TYPEMASK_AY_IGNORE: Final = 0x080
TYPEMASK_AZ_IGNORE: Final = 0x100
TYPEMASK_FORCE_SET: Final = 0x200
TYPEMASK_YAW_IGNORE: Final = 0x400
TYPEMASK_YAW_RATE_IGNORE: Final = 0x800
#: ArduPilot reads the mask per group: any bit of a group ignores the whole group.
TYPEMASK_POSITION_IGNORE: Final = TYPEMASK_X_IGNORE | TYPEMASK_Y_IGNORE | TYPEMASK_Z_IGNORE
TYPEMASK_VELOCITY_IGNORE: Final = TYPEMASK_VX_IGNORE | TYPEMASK_VY_IGNORE | TYPEMASK_VZ_IGNORE
TYPEMASK_ACCEL_IGNORE: Final = TYPEMASK_AX_IGNORE | TYPEMASK_AY_IGNORE | TYPEMASK_AZ_IGNORE

# --- commands ---------------------------------------------------------------------------------
MAV_CMD_NAV_LAND: Final = 21
MAV_CMD_NAV_TAKEOFF: Final = 22
MAV_CMD_DO_SET_MODE: Final = 176
#: Home (param1 = 1: where the vehicle is); ArduPilot then keeps it there when it arms.
MAV_CMD_DO_SET_HOME: Final = 179
#: The walking wheels (param1: speed command in [-1, 1] of the maximum walking speed).
MAV_CMD_DO_SET_ACTUATOR: Final = 187
MAV_CMD_COMPONENT_ARM_DISARM: Final = 400
MAV_CMD_SET_MESSAGE_INTERVAL: Final = 511
MAV_CMD_REQUEST_MESSAGE: Final = 512
#: COMPONENT_ARM_DISARM param2 that skips the pre-arm checks (SITL and tests only).
ARM_FORCE_MAGIC: Final = 21196

# --- RC_CHANNELS_OVERRIDE (the walk on ArduPilot) --------------------------------------------
#: A channel's value that leaves it as it is: chan1..8 UINT16_MAX; chan9..18 0 or UINT16_MAX.
RC_OVERRIDE_IGNORE: Final = 65535
#: chan9..18's other "leave it" value.
RC_OVERRIDE_IGNORE_HIGH: Final = 0
#: UINT16_MAX - 1: the channel released back to the radio (chan1..8: 0 does it too).
RC_OVERRIDE_RELEASE: Final = 65534
#: How many channels RC_CHANNELS_OVERRIDE carries (MAVLink 2).
RC_OVERRIDE_CHANNELS: Final = 18
#: ArduPilot's SERVOn_FUNCTION of an output that copies RC input n (RCPassThru).
SERVO_FUNCTION_RC_PASSTHRU: Final = 1
#: ArduPilot's SERVOn_FUNCTION RCIN1: RCIN n (the output copies RC input n) is this + n - 1.
SERVO_FUNCTION_RCIN1: Final = 51

# --- COMMAND_ACK results ----------------------------------------------------------------------
MAV_RESULT_ACCEPTED: Final = 0
MAV_RESULT_TEMPORARILY_REJECTED: Final = 1
MAV_RESULT_DENIED: Final = 2
MAV_RESULT_UNSUPPORTED: Final = 3
MAV_RESULT_FAILED: Final = 4
MAV_RESULT_IN_PROGRESS: Final = 5
MAV_RESULT_CANCELLED: Final = 6
MAV_RESULT_NAMES: Final[dict[int, str]] = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}

# --- STATUSTEXT severities -------------------------------------------------------------------
#: MAV_SEVERITY_CRITICAL: the SITL's collision reports come with it.
MAV_SEVERITY_CRITICAL: Final = 2

# --- EXTENDED_SYS_STATE landed_state ----------------------------------------------------------
MAV_LANDED_STATE_UNDEFINED: Final = 0
MAV_LANDED_STATE_ON_GROUND: Final = 1
MAV_LANDED_STATE_IN_AIR: Final = 2
MAV_LANDED_STATE_TAKEOFF: Final = 3
MAV_LANDED_STATE_LANDING: Final = 4

# --- message ids ---------------------------------------------------
MSG_ID_HEARTBEAT: Final = 0
MSG_ID_PARAM_VALUE: Final = 22
MSG_ID_ATTITUDE: Final = 30
MSG_ID_LOCAL_POSITION_NED: Final = 32
MSG_ID_RC_CHANNELS_OVERRIDE: Final = 70
MSG_ID_GLOBAL_POSITION_INT: Final = 33
MSG_ID_COMMAND_ACK: Final = 77
MSG_ID_SET_POSITION_TARGET_LOCAL_NED: Final = 84
MSG_ID_AUTOPILOT_VERSION: Final = 148
MSG_ID_EXTENDED_SYS_STATE: Final = 245
MSG_ID_HOME_POSITION: Final = 242
MSG_ID_STATUSTEXT: Final = 253

# --- ArduCopter custom modes (HEARTBEAT custom_mode) -------------------------------------------
COPTER_MODE_STABILIZE: Final = 0
COPTER_MODE_ACRO: Final = 1
COPTER_MODE_ALT_HOLD: Final = 2
COPTER_MODE_AUTO: Final = 3
COPTER_MODE_GUIDED: Final = 4
COPTER_MODE_LOITER: Final = 5
COPTER_MODE_RTL: Final = 6
COPTER_MODE_CIRCLE: Final = 7
COPTER_MODE_LAND: Final = 9
COPTER_MODE_POSHOLD: Final = 16
COPTER_MODE_BRAKE: Final = 17

# --- PX4 custom modes: custom_mode = main << 16 | sub << 24 -----------------------------------
PX4_MAIN_MODE_MANUAL: Final = 1
PX4_MAIN_MODE_ALTCTL: Final = 2
PX4_MAIN_MODE_POSCTL: Final = 3
PX4_MAIN_MODE_AUTO: Final = 4
PX4_MAIN_MODE_ACRO: Final = 5
PX4_MAIN_MODE_OFFBOARD: Final = 6
PX4_MAIN_MODE_STABILIZED: Final = 7
PX4_AUTO_SUB_MODE_READY: Final = 1
PX4_AUTO_SUB_MODE_TAKEOFF: Final = 2
PX4_AUTO_SUB_MODE_LOITER: Final = 3
PX4_AUTO_SUB_MODE_MISSION: Final = 4
PX4_AUTO_SUB_MODE_RTL: Final = 5
PX4_AUTO_SUB_MODE_LAND: Final = 6

# --- sentinels --------------------------------------------------------------------------------
#: GLOBAL_POSITION_INT hdg when the heading is unknown.
HDG_UNKNOWN: Final = 65535
