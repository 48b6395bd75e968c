"""CiA 402 state machine tables: every state decoded and encoded, every command, the host's
walk to operation enabled and the drive's transitions."""
from __future__ import annotations

import pytest

from his_control.io import cia402
from his_control.io.drive import STATES

# A statusword per state as drives send them (manufacturer bits set where harmless).
STATUSWORDS = {
    'not_ready': 0x0000,
    'switch_on_disabled': 0x0250,
    'ready_to_switch_on': 0x0231,
    'switched_on': 0x0233,
    'operation_enabled': 0x0637,
    'quick_stop_active': 0x0217,
    'fault_reaction_active': 0x021F,
    'fault': 0x0218,
}


def test_the_state_names_are_the_drive_interface_s() -> None:
    assert set(cia402.CIA402_STATES) <= set(STATES)
    assert len(cia402.CIA402_STATES) == 8


@pytest.mark.parametrize('state,word', sorted(STATUSWORDS.items()))
def test_decode_statusword(state: str, word: int) -> None:
    assert cia402.decode_statusword(word) == state
    # Bits outside the state's mask (voltage, warning, remote, target reached) do not matter.
    mask = 0x6F if state in ('ready_to_switch_on', 'switched_on', 'operation_enabled',
                             'quick_stop_active') else 0x4F
    assert cia402.decode_statusword(word | (0xFFFF & ~mask)) == state


@pytest.mark.parametrize('state', cia402.CIA402_STATES)
def test_encode_decode_round_trip(state: str) -> None:
    word = cia402.encode_statusword(state, cia402.SW_REMOTE)
    assert cia402.decode_statusword(word) == state
    assert word & cia402.SW_REMOTE
    assert bool(word & cia402.SW_FAULT_BIT) == (state in cia402.FAULT_STATES)


def test_undefined_patterns_are_unknown() -> None:
    # switched on without ready to switch on, and quick stop bit patterns of no state.
    assert cia402.decode_statusword(0x0002) == 'unknown'
    assert cia402.decode_statusword(0x0061) == 'unknown'
    with pytest.raises(ValueError):
        cia402.encode_statusword('enabled')


@pytest.mark.parametrize('word,command', [
    (0x00, 'disable_voltage'), (0x0D, 'disable_voltage'), (0x02, 'quick_stop'),
    (0x0B, 'quick_stop'), (0x06, 'shutdown'), (0x0E, 'shutdown'), (0x07, 'switch_on'),
    (0x0F, 'enable_operation'), (0x8F, 'enable_operation')])
def test_decode_command(word: int, command: str) -> None:
    assert cia402.decode_command(word) == command


def test_command_constants() -> None:
    assert (cia402.CW_SHUTDOWN, cia402.CW_SWITCH_ON, cia402.CW_ENABLE_OPERATION,
            cia402.CW_DISABLE_VOLTAGE, cia402.CW_QUICK_STOP, cia402.CW_FAULT_RESET) == \
        (0x06, 0x07, 0x0F, 0x00, 0x02, 0x80)
    assert cia402.PROFILE_VELOCITY_MODE == 3
    assert (cia402.CONTROLWORD, cia402.STATUSWORD, cia402.TARGET_VELOCITY,
            cia402.VELOCITY_ACTUAL, cia402.POSITION_ACTUAL) == \
        (0x6040, 0x6041, 0x60FF, 0x606C, 0x6064)


def test_fault_reset_is_a_rising_edge() -> None:
    assert cia402.is_fault_reset_edge(0x00, 0x80)
    assert cia402.is_fault_reset_edge(0x0F, 0x8F)
    assert not cia402.is_fault_reset_edge(0x80, 0x80)
    assert not cia402.is_fault_reset_edge(0x00, 0x0F)
    assert cia402.device_transition('fault', 0x80, previous=0x00) == 'switch_on_disabled'
    assert cia402.device_transition('fault', 0x80, previous=0x80) == 'fault'
    assert cia402.device_transition('fault', 0x0F, previous=0x00) == 'fault'


@pytest.mark.parametrize('state,word,after', [
    ('switch_on_disabled', 0x06, 'ready_to_switch_on'),      # 2
    ('ready_to_switch_on', 0x07, 'switched_on'),             # 3
    ('ready_to_switch_on', 0x0F, 'operation_enabled'),       # 3 + 4
    ('switched_on', 0x0F, 'operation_enabled'),              # 4
    ('operation_enabled', 0x07, 'switched_on'),              # 5
    ('switched_on', 0x06, 'ready_to_switch_on'),             # 6
    ('ready_to_switch_on', 0x00, 'switch_on_disabled'),      # 7
    ('ready_to_switch_on', 0x02, 'switch_on_disabled'),      # 7
    ('operation_enabled', 0x06, 'ready_to_switch_on'),       # 8
    ('operation_enabled', 0x00, 'switch_on_disabled'),       # 9
    ('switched_on', 0x00, 'switch_on_disabled'),             # 10
    ('switched_on', 0x02, 'switch_on_disabled'),             # 10
    ('operation_enabled', 0x02, 'quick_stop_active'),        # 11
    ('quick_stop_active', 0x00, 'switch_on_disabled'),       # 12
    ('quick_stop_active', 0x0F, 'operation_enabled'),        # 16
    ('quick_stop_active', 0x06, 'quick_stop_active'),
    ('switch_on_disabled', 0x0F, 'switch_on_disabled'),      # no jump over states
    ('switch_on_disabled', 0x07, 'switch_on_disabled'),
    ('not_ready', 0x06, 'not_ready'),
    ('fault_reaction_active', 0x80, 'fault_reaction_active'),
])
def test_device_transition(state: str, word: int, after: str) -> None:
    assert cia402.device_transition(state, word) == after


@pytest.mark.parametrize('state', cia402.CIA402_STATES)
def test_next_controlword_walks_to_operation_enabled(state: str) -> None:
    """The host's walk and the drive's transitions meet: from every state that the host can
    leave, operation enabled is reached in at most four commands."""
    current, previous = state, 0x00
    for _ in range(4):
        if current == 'operation_enabled':
            break
        word = cia402.next_controlword(current)
        if word is None:
            assert current in ('not_ready', 'fault_reaction_active')
            return
        current = cia402.device_transition(current, word, previous)
        previous = word
    assert current == 'operation_enabled'
    assert cia402.next_controlword('operation_enabled') == cia402.CW_ENABLE_OPERATION
    assert cia402.next_controlword('unknown') is None
