"""A DBC generated from the drive's EDS, so cantools (which has no CANopen/EDS support) decodes our logs.

One message per node for each valid PDO of the EDS (signals from its default mapping), EMCY,
heartbeat and the SDO pair, plus NMT and SYNC once. Positions are in increments, or in mm when a
machine is given (factor 1 / increments per mm of that node's axis).
"""

from __future__ import annotations

import re
from pathlib import Path

from canopen import objectdictionary as cood

from . import protocol as p

_BITS = {cood.BOOLEAN: 1, cood.INTEGER8: 8, cood.UNSIGNED8: 8, cood.INTEGER16: 16,
         cood.UNSIGNED16: 16, cood.INTEGER32: 32, cood.UNSIGNED32: 32}
_SIGNED = {cood.INTEGER8, cood.INTEGER16, cood.INTEGER32}
_KNOWN = {(o.index, o.subindex): o.name for o in (p.CONTROLWORD, p.STATUSWORD, p.TARGET_POSITION,
                                                  p.POSITION_ACTUAL, p.VELOCITY_ACTUAL, p.TORQUE_ACTUAL)}
_POSITION = {p.OD_TARGET_POSITION, p.OD_POSITION_ACTUAL, p.OD_POSITION_DEMAND, p.OD_FOLLOWING_ERROR_ACTUAL}
_UNITS = {p.OD_VELOCITY_ACTUAL: "inc/s", p.OD_TORQUE_ACTUAL: "permille"}


def _ident(name: str) -> str:
    s = re.sub(r"[^0-9A-Za-z_]+", "_", name).strip("_").lower()
    return s if s and not s[0].isdigit() else "_" + s


def _signal(name: str, start: int, bits: int, signed: bool, receiver: str, factor: float = 1.0,
            unit: str = "") -> str:
    if signed:
        lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    else:
        lo, hi = 0, (1 << bits) - 1
    return (f' SG_ {name} : {start}|{bits}@1{"-" if signed else "+"} ({factor:.12g},0) '
            f'[{lo * factor:.12g}|{hi * factor:.12g}] "{unit}" {receiver}')


def make_dbc(eds: str | Path | None = None, nodes=p.AXIS_NODES, machine=None) -> str:
    """DBC text for ``nodes`` from the EDS at ``eds`` (default: the shipped drive EDS)."""
    eds = str(eds or p.eds_path())
    nodes = tuple(nodes)
    scale = {}
    if machine is not None:
        for s in p.axis_scales(machine, nodes):
            scale[s.node] = s.increments_per_mm
    drives = [f"Drive{n}" for n in nodes]
    msgs: list[str] = []
    comments: list[str] = []
    values: list[str] = []

    def message(can_id: int, name: str, dlc: int, sender: str, signals: list[str], comment: str) -> None:
        msgs.append(f"BO_ {can_id} {name}: {dlc} {sender}\n" + "\n".join(signals))
        comments.append(f'CM_ BO_ {can_id} "{comment}";')

    od0 = cood.import_od(eds, node_id=nodes[0] if nodes else 1)
    sync_id = od0[p.OD_COB_ID_SYNC].default & 0x7FF
    message(p.NMT_COB_ID, "NMT", 2, "Host",
            [_signal("command", 0, 8, False, ",".join(drives)),
             _signal("node_id", 8, 8, False, ",".join(drives))],
            "NMT module control (node 0 = all)")
    values.append(f'VAL_ {p.NMT_COB_ID} command 1 "start" 2 "stop" 128 "pre_operational" '
                  f'129 "reset_node" 130 "reset_communication" ;')
    message(sync_id, "SYNC", 0, "Host", [], "SYNC: the drives latch RPDO targets and answer TPDOs")

    for n in nodes:
        od = cood.import_od(eds, node_id=n)
        drive = f"Drive{n}"
        ipm = scale.get(n)
        for comm_base, map_base, kind in ((p.OD_RPDO_COMM, p.OD_RPDO_MAP, "RPDO"),
                                          (p.OD_TPDO_COMM, p.OD_TPDO_MAP, "TPDO")):
            for k in range(512):
                if comm_base + k not in od:
                    break
                cob = od[comm_base + k][1].default
                if cob & p.COB_ID_INVALID:
                    continue
                mp = od[map_base + k]
                count = mp[0].default
                signals, offset = [], 0
                sender, receiver = ("Host", drive) if kind == "RPDO" else (drive, "Host")
                for s in range(1, count + 1):
                    entry = mp[s].default
                    index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
                    obj = od[index]
                    var = obj if isinstance(obj, cood.ODVariable) else obj[sub]
                    name = _KNOWN.get((index, sub), _ident(var.name))
                    factor, unit = 1.0, _UNITS.get(index, "")
                    if index in _POSITION:
                        factor, unit = (1.0 / ipm, "mm") if ipm else (1.0, "inc")
                    elif index == p.OD_VELOCITY_ACTUAL and ipm:
                        factor, unit = 1.0 / ipm, "mm/s"
                    signals.append(_signal(name, offset, bits, var.data_type in _SIGNED, receiver, factor, unit))
                    offset += bits
                message(cob & 0x7FF, f"{kind}{k + 1}_node{n}", offset // 8, sender, signals,
                        f"{kind}{k + 1} of node {n} (transmission type {od[comm_base + k][2].default})")
        emcy = od[p.OD_COB_ID_EMCY].default & 0x7FF
        message(emcy, f"EMCY_node{n}", 8, drive,
                [_signal("error_code", 0, 16, False, "Host"),
                 _signal("error_register", 16, 8, False, "Host"),
                 _signal("manufacturer", 24, 40, False, "Host")],
                f"emergency of node {n}")
        values.append(f'VAL_ {emcy} error_code 0 "error_reset" {p.EMCY_FOLLOWING_ERROR} "following_error" '
                      f'{p.EMCY_RPDO_TIMEOUT} "rpdo_timeout" {p.EMCY_PDO_LENGTH} "pdo_length" '
                      f'{p.EMCY_PDO_LENGTH_EXCEEDED} "pdo_length_exceeded" ;')
        hb = p.HEARTBEAT_BASE + n
        message(hb, f"HEARTBEAT_node{n}", 1, drive, [_signal("nmt_state", 0, 8, False, "Host")],
                f"heartbeat / boot-up of node {n}")
        values.append(f'VAL_ {hb} nmt_state 0 "boot_up" 4 "stopped" 5 "operational" 127 "pre_operational" ;')
        for base, name, sender, receiver in ((p.SDO_RX_BASE, "SDO_rx", "Host", drive),
                                             (p.SDO_TX_BASE, "SDO_tx", drive, "Host")):
            message(base + n, f"{name}_node{n}", 8, sender,
                    [_signal("command", 0, 8, False, receiver), _signal("index", 8, 16, False, receiver),
                     _signal("subindex", 24, 8, False, receiver), _signal("data", 32, 32, False, receiver)],
                    f"SDO {'request to' if name == 'SDO_rx' else 'answer of'} node {n} (expedited view)")

    head = ['VERSION ""', "", "NS_ :", "\tCM_", "\tVAL_", "", "BS_:", "",
            "BU_: Host " + " ".join(drives), ""]
    return "\n".join(head + ["\n\n".join(msgs), ""] + comments + values) + "\n"


def write_dbc(path: str | Path, eds: str | Path | None = None, nodes=p.AXIS_NODES, machine=None) -> Path:
    path = Path(path)
    path.write_text(make_dbc(eds, nodes, machine))
    return path
