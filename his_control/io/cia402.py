"""CiA 402 (IEC 61800-7-201) drive profile, pure: object indexes, the power state machine.

What both sides of a CANopen drive link need and nothing else: the objects a velocity
drive is driven through, the statusword decoded to the state names of
:data:`his_control.io.drive.STATES`, the controlword commands, the next command toward
operation enabled (the host's walk) and the drive's own transition on a controlword (the
simulated drive's state machine). No CAN, no clock: every function is a table lookup, so the
whole state machine is testable at once.
"""
from __future__ import annotations

# Communication profile (CiA 301) objects.
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
IDENTITY = 0x1018
#: 0x1018's sub-indexes.
IDENTITY_SUBS = {'vendor_id': 1, 'product_code': 2, 'revision': 3, 'serial': 4}
#: Heartbeat frames (and the boot-up message) are sent on 0x700 + the producer's node id.
HEARTBEAT_COB_BASE = 0x700
#: The NMT state byte of a heartbeat from a node in operational.
NMT_OPERATIONAL = 0x05
#: EMCY error code of a heartbeat (or life guarding) event: monitoring 0x81xx, CAN 0x8130.
EMCY_HEARTBEAT_ERROR = 0x8130

# Drive profile (CiA 402) objects.
ABORT_CONNECTION_OPTION = 0x6007
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TORQUE_ACTUAL = 0x6077
CURRENT_ACTUAL = 0x6078
TARGET_VELOCITY = 0x60FF

#: Modes of operation (0x6060): the one this package drives.
PROFILE_VELOCITY_MODE = 3

#: Abort connection option codes (0x6007): the drive's reaction to a lost connection (a
#: heartbeat error, bus off): nothing, a fault, disable voltage, or the quick stop command.
#: Negative values are the manufacturer's.
ABORT_NO_ACTION = 0
ABORT_FAULT = 1
ABORT_DISABLE_VOLTAGE = 2
ABORT_QUICK_STOP = 3

# Controlword commands (bits 0-3 and 7).
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_DISABLE_OPERATION = 0x07
CW_ENABLE_OPERATION = 0x0F
#: Fault reset acts on the rising edge of bit 7: send it after a word with bit 7 low.
CW_FAULT_RESET = 0x80
CW_FAULT_RESET_BIT = 0x80

# Statusword bits beyond the state bits.
SW_VOLTAGE_ENABLED = 0x0010
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_FAULT_BIT = 0x0008

#: (mask, value, state) in decoding order, per IEC 61800-7-201 table 30.
_STATUS_PATTERNS: tuple[tuple[int, int, str], ...] = (
    (0x4F, 0x00, 'not_ready'),
    (0x4F, 0x40, 'switch_on_disabled'),
    (0x6F, 0x21, 'ready_to_switch_on'),
    (0x6F, 0x23, 'switched_on'),
    (0x6F, 0x27, 'operation_enabled'),
    (0x6F, 0x07, 'quick_stop_active'),
    (0x4F, 0x0F, 'fault_reaction_active'),
    (0x4F, 0x08, 'fault'),
)
#: The state bits a drive shows in each state (bit 5, quick stop, is 1 = "not active").
_STATE_BITS = {state: value for _, value, state in _STATUS_PATTERNS}
#: Every state of the power state machine, in the order of the standard's figure.
CIA402_STATES = tuple(state for _, _, state in _STATUS_PATTERNS)
FAULT_STATES = ('fault_reaction_active', 'fault')


def consumer_heartbeat_entry(node_id: int, time_ms: int) -> int:
    """A consumer heartbeat time entry (0x1016:01..): the producer's node id in bits 16-23, the
    time in ms in bits 0-15 (0: that entry off). ValueError outside those ranges."""
    if not 0 <= node_id <= 127 or not 0 <= time_ms <= 0xFFFF:
        raise ValueError(f'consumer heartbeat node {node_id} (0..127), time {time_ms} ms '
                         f'(0..65535)')
    return node_id << 16 | time_ms


def decode_consumer_heartbeat(entry: int) -> tuple[int, int]:
    """(node id, time in ms) of a 0x1016 entry; bits 24-31 are reserved (ignored)."""
    return (entry >> 16) & 0xFF, entry & 0xFFFF


def decode_statusword(statusword: int) -> str:
    """The power state a statusword shows, or 'unknown' for a pattern the standard does not
    define (a drive mid-update, a wrong object mapped)."""
    for mask, value, state in _STATUS_PATTERNS:
        if statusword & mask == value:
            return state
    return 'unknown'


def encode_statusword(state: str, extra: int = 0) -> int:
    """The statusword a drive in ``state`` reports: its state bits, voltage enabled where
    the power stage is live, and ``extra`` (remote, target reached, warning...)."""
    try:
        bits = _STATE_BITS[state]
    except KeyError:
        raise ValueError(f'not a CiA 402 state: {state!r}') from None
    if state in ('ready_to_switch_on', 'switched_on', 'operation_enabled',
                 'quick_stop_active', 'fault_reaction_active'):
        bits |= SW_VOLTAGE_ENABLED
    return (bits | extra) & 0xFFFF


def decode_command(controlword: int) -> str:
    """The device control command in a controlword (bits 0-3; bit 7 is the edge-triggered
    fault reset, see :func:`is_fault_reset_edge`): 'disable_voltage', 'quick_stop',
    'shutdown', 'switch_on' (= disable operation) or 'enable_operation'."""
    if controlword & 0x02 == 0:
        return 'disable_voltage'
    if controlword & 0x04 == 0:
        return 'quick_stop'
    if controlword & 0x01 == 0:
        return 'shutdown'
    if controlword & 0x08 == 0:
        return 'switch_on'
    return 'enable_operation'


def is_fault_reset_edge(previous: int, controlword: int) -> bool:
    """True on the rising edge of bit 7, the only thing that resets a fault."""
    return not previous & CW_FAULT_RESET_BIT and bool(controlword & CW_FAULT_RESET_BIT)


def next_controlword(state: str) -> int | None:
    """The controlword that moves a drive in ``state`` one step toward operation enabled;
    None where the host can only wait (not ready, fault reaction) or the state is unknown.

    In fault it is the fault reset, which only acts as a rising edge: the caller sends a word
    with bit 7 low first. From quick stop active the way back goes through switch on
    disabled (disable voltage), which every quick stop option code allows.
    """
    return {
        'switch_on_disabled': CW_SHUTDOWN,
        'ready_to_switch_on': CW_SWITCH_ON,
        'switched_on': CW_ENABLE_OPERATION,
        'operation_enabled': CW_ENABLE_OPERATION,
        'quick_stop_active': CW_DISABLE_VOLTAGE,
        'fault': CW_FAULT_RESET,
    }.get(state)


def device_transition(state: str, controlword: int, previous: int = 0) -> str:
    """The drive's side: the state after receiving ``controlword`` (``previous`` was the one
    before, for the fault reset edge) in ``state``. Transitions 2-12, 15 and 16 of the
    standard; 0/1 (power up), 13/14 (a fault) are the drive's own and not commanded.
    Quick stop active stays until disable voltage or enable operation (option codes 5-8).
    """
    if state == 'fault':
        return 'switch_on_disabled' if is_fault_reset_edge(previous, controlword) else state
    if state in ('not_ready', 'fault_reaction_active'):
        return state
    command = decode_command(controlword)
    table: dict[str, dict[str, str]] = {
        'switch_on_disabled': {'shutdown': 'ready_to_switch_on'},
        'ready_to_switch_on': {'switch_on': 'switched_on',
                               'enable_operation': 'operation_enabled',
                               'disable_voltage': 'switch_on_disabled',
                               'quick_stop': 'switch_on_disabled'},
        'switched_on': {'enable_operation': 'operation_enabled',
                        'shutdown': 'ready_to_switch_on',
                        'disable_voltage': 'switch_on_disabled',
                        'quick_stop': 'switch_on_disabled'},
        'operation_enabled': {'switch_on': 'switched_on',
                              'shutdown': 'ready_to_switch_on',
                              'disable_voltage': 'switch_on_disabled',
                              'quick_stop': 'quick_stop_active'},
        'quick_stop_active': {'disable_voltage': 'switch_on_disabled',
                              'enable_operation': 'operation_enabled'},
    }
    return table.get(state, {}).get(command, state)
