"""The frame plan: bus-load figures of design.md section 6 by hand, COB-IDs, scaling, EDS and DBC."""

from __future__ import annotations

import math
import struct

import cantools
import canopen
import pytest

from pcbgantry.can import protocol as p
from pcbgantry.can.dbc import make_dbc
from pcbgantry.machine import default_machine

# ---------------------------------------------------------------------------------------------
# Bus load, against numbers worked out by hand from the classical CAN frame layout:
# SOF 1 + ID 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + data 8n + CRC 15 + CRC del 1 + ACK 2 + EOF 7
# + IFS 3 = 47 + 8n. Stuffing can hit the 34 + 8n bits from SOF to the end of the CRC, at most one
# stuff bit per 4 bits after the first: floor((33 + 8n) / 4).


def test_frame_bits_by_hand():
    assert p.frame_bits(0) == 47
    assert p.frame_bits(6) == 95
    assert p.frame_bits(8) == 111
    assert p.frame_bits(0, stuffed=True) == 47 + 8  # floor(33/4) = 8
    assert p.frame_bits(6, stuffed=True) == 95 + 20  # floor(81/4) = 20
    assert p.frame_bits(8, stuffed=True) == 111 + 24  # floor(97/4) = 24
    with pytest.raises(ValueError):
        p.frame_bits(9)


def test_eight_byte_frames_per_second():
    # design.md: 8 bytes = 111-135 bits, 7,400-9,000 frames/s at most on 1 Mbit/s
    assert int(1e6 / p.frame_bits(8, stuffed=True)) == 7407
    assert int(1e6 / p.frame_bits(8)) == 9009


def test_sync_rpdo1_tpdo1_at_1khz_is_62_to_75_percent():
    # SYNC (0 B) + 3 RPDO1 (6 B) + 3 TPDO1 (6 B) per cycle:
    # unstuffed 47 + 6 * 95 = 617 bits, worst 55 + 6 * 115 = 745 bits, times 1000 per second
    load = p.bus_load([(0, 1000), (6, 3000), (6, 3000)])
    assert load.bits_per_s_min == 617_000
    assert load.bits_per_s_max == 745_000
    assert math.floor(load.min * 100 + 0.5) == 62 and math.floor(load.max * 100 + 0.5) == 75  # 61.7, 74.5
    # the same from the CSP layout helper, with TPDO2 left out
    lay = p.csp_bus_load(3, 0.001, (p.RPDO1, p.TPDO1))
    assert (lay.min, lay.max) == (load.min, load.max)


def test_at_500hz_is_31_to_37_percent():
    lay = p.csp_bus_load(3, 0.002, (p.RPDO1, p.TPDO1))
    assert lay.bits_per_s_min == 617 * 500 and lay.bits_per_s_max == 745 * 500
    assert math.floor(lay.min * 100 + 0.5) == 31 and math.floor(lay.max * 100 + 0.5) == 37  # 30.85, 37.25


def test_tpdo2_every_cycle_at_1khz_is_over_the_limit():
    # TPDO2 = velocity (4 B) + torque (2 B) = 6 B: 617 + 3 * 95 = 902, 745 + 3 * 115 = 1090 bits.
    # (design.md's 88-106 percent is what a 5-byte TPDO2 gives: 617 + 3 * 87, 745 + 3 * 105.)
    tp2_every_cycle = p.PdoLayout("TPDO2", "tx", 2, p.TPDO2_BASE, 1, p.TPDO2.objects)
    lay = p.csp_bus_load(3, 0.001, (p.RPDO1, p.TPDO1, tp2_every_cycle))
    assert lay.bits_per_s_min == 902_000 and lay.bits_per_s_max == 1_090_000
    assert lay.max > p.BUS_LOAD_LIMIT
    five = p.bus_load([(0, 1000), (6, 6000), (5, 3000)])
    assert round(five.min * 100) == 88 and round(five.max * 100) == 106


def test_default_layout_at_2ms_is_well_below_the_limit():
    lay = p.csp_bus_load(3, 0.002, heartbeat_ms=100)
    # TPDO2 every 10th SYNC: + 3 * 50/s * (95 | 115) bits, heartbeat 3 * 10/s * (55 | 65) bits
    assert lay.bits_per_s_min == 617 * 500 + 3 * 50 * 95 + 3 * 10 * 55
    assert lay.bits_per_s_max == 745 * 500 + 3 * 50 * 115 + 3 * 10 * 65
    assert lay.max < 0.45


# ---------------------------------------------------------------------------------------------
# COB-IDs, frames, states, scaling


def test_cob_ids_are_the_predefined_connection_set():
    n = 3
    assert p.EMCY_BASE + n == 0x83
    assert p.TPDO1.cob_id(n) == 0x183 and p.RPDO1.cob_id(n) == 0x203 and p.TPDO2.cob_id(n) == 0x283
    assert p.SDO_RX_BASE + n == 0x603 and p.SDO_TX_BASE + n == 0x583 and p.HEARTBEAT_BASE + n == 0x703
    assert p.SYNC_COB_ID == 0x080 and p.NMT_COB_ID == 0


def test_rpdo1_bytes_match_the_design_example():
    # design.md: "(ts) vcan0 201#0F00A8250000" = controlword 0x000F, target 0x000025A8 = 9640
    assert p.pack_rpdo1(0x0F, 9640) == bytes.fromhex("0F00A8250000")
    assert p.unpack_rpdo1(bytes.fromhex("0F00A8250000")) == (0x0F, 9640)
    assert p.pack_tpdo1(0x1237, -5) == struct.pack("<Hi", 0x1237, -5)
    assert p.pack_tpdo2(-100, 12) == struct.pack("<ih", -100, 12)
    assert p.RPDO1.dlc == p.TPDO1.dlc == p.TPDO2.dlc == 6
    assert p.CONTROLWORD.mapping == 0x60400010 and p.TARGET_POSITION.mapping == 0x607A0020


@pytest.mark.parametrize("sw,state", [
    (0x0040, "SWITCH ON DISABLED"), (0x0250, "SWITCH ON DISABLED"), (0x0021, "READY TO SWITCH ON"),
    (0x0231, "READY TO SWITCH ON"), (0x0023, "SWITCHED ON"), (0x0027, "OPERATION ENABLED"),
    (0x1237, "OPERATION ENABLED"), (0x0007, "QUICK STOP ACTIVE"), (0x0008, "FAULT"),
    (0x2218, "FAULT"), (0x000F, "FAULT REACTION ACTIVE"), (0x0000, "NOT READY TO SWITCH ON"),
])
def test_statusword_states(sw, state):
    assert p.state_of(sw) == state


def test_scaling_from_the_machine():
    sc = p.axis_scales(default_machine())
    assert [s.increments_per_mm for s in sc] == [80.0, 80.0, 400.0]  # GT2 belt, belt, T8 screw
    assert [s.node for s in sc] == [1, 2, 3]
    assert sc[0].to_increments(120.5) == 9640
    assert sc[2].to_increments(-0.0025) == -1
    assert sc[2].to_mm(400) == 1.0


def test_interpolation_period():
    assert p.interpolation_period(0.002) == (2, -3)
    assert p.interpolation_period(0.0005) == (5, -4)
    assert p.interpolation_period(0.01) == (1, -2)
    v, i = p.interpolation_period(0.00025)
    assert v * 10.0 ** i == pytest.approx(0.00025)


# ---------------------------------------------------------------------------------------------
# EDS and DBC


def test_eds_defaults_are_the_frame_plan():
    od = canopen.objectdictionary.import_od(str(p.eds_path()), node_id=2)
    for layout in p.CSP_PDOS:
        comm, mp = od[layout.comm_index], od[layout.map_index]
        assert comm[1].default == layout.cob_id(2)
        assert comm[2].default == layout.transmission_type
        assert mp[0].default == len(layout.objects)
        assert [mp[i + 1].default for i in range(len(layout.objects))] == [o.mapping for o in layout.objects]
    assert od[0x1000].default & 0xFFFF == 402
    assert od[0x6502].default & (1 << 7)  # CSP advertised
    assert od[0x1014].default == 0x82 and od[0x1005].default == 0x80


def test_dbc_loads_in_cantools_and_decodes_the_frames():
    db = cantools.database.load_string(make_dbc(), "dbc")
    names = {m.name for m in db.messages}
    for n in (1, 2, 3):
        assert {f"RPDO1_node{n}", f"TPDO1_node{n}", f"TPDO2_node{n}", f"EMCY_node{n}",
                f"HEARTBEAT_node{n}", f"SDO_rx_node{n}", f"SDO_tx_node{n}"} <= names
    assert {"SYNC", "NMT"} <= names
    assert db.get_message_by_name("RPDO1_node1").frame_id == 0x201
    assert db.decode_message(0x201, bytes.fromhex("0F00A8250000")) == {"controlword": 15, "target_position": 9640}
    assert db.decode_message(0x182, p.pack_tpdo1(0x1237, -77)) == {"statusword": 0x1237, "position_actual": -77}
    assert db.decode_message(0x283, p.pack_tpdo2(-4000, -125)) == {"velocity_actual": -4000, "torque_actual": -125}
    emcy = db.decode_message(0x83, p.pack_emcy(0x8611, 0x21), decode_choices=False)
    assert emcy["error_code"] == 0x8611 and emcy["error_register"] == 0x21
    assert db.decode_message(0x701, b"\x05") == {"nmt_state": "operational"}
    assert db.decode_message(0x080, b"") == {}


def test_dbc_in_mm_with_a_machine():
    db = cantools.database.load_string(make_dbc(machine=default_machine()), "dbc")
    assert db.decode_message(0x201, p.pack_rpdo1(0x0F, 9640))["target_position"] == pytest.approx(120.5)
    assert db.decode_message(0x183, p.pack_tpdo1(0x27, 400))["position_actual"] == pytest.approx(1.0)


# ---------------------------------------------------------------------------------------------
# Frames


def test_frame_is_the_message_python_can_would_make(tmp_path):
    import copy

    import can

    payload = p.pack_rpdo1(0x0F, 9640)
    f = p.Frame.data_frame(0x201, payload, 1.5, "vcan0", False)
    m = can.Message(arbitration_id=0x201, data=payload, is_extended_id=False, timestamp=1.5,
                    channel="vcan0", is_rx=False)
    assert f.equals(m) and m.equals(f)
    assert bytes(f.data) == payload and f.dlc == 6 and not f.is_fd
    # the same candump line as python-can's own message
    for name, msg in (("frame.log", f), ("message.log", m)):
        with can.Logger(str(tmp_path / name)) as log:
            log.on_message_received(msg)
    assert (tmp_path / "frame.log").read_text() == (tmp_path / "message.log").read_text()
    assert "201#0F00A8250000" in (tmp_path / "frame.log").read_text()
    # a deep copy (what the virtual bus makes per receiver) is equal and independent
    c = copy.deepcopy(f)
    assert c is not f and c.equals(f) and type(c) is p.Frame
    f.data = bytearray(b"\x01")  # a mutable payload put there by hand is copied, not shared
    c = copy.deepcopy(f)
    c.data[0] = 2
    assert f.data == bytearray(b"\x01")


def test_frame_through_the_virtual_bus():
    import uuid

    import can

    ch = uuid.uuid4().hex
    with can.Bus(interface="virtual", channel=ch) as tx, can.Bus(interface="virtual", channel=ch) as rx:
        tx.send(p.Frame.data_frame(0x181, p.pack_tpdo1(0x1237, -5)))
        got = rx.recv(1.0)
    assert got.arbitration_id == 0x181 and got.dlc == 6 and got.is_rx
    assert p.unpack_tpdo1(got.data) == (0x1237, -5)
