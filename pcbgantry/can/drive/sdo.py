"""The drive's SDO server: expedited and segmented upload/download, the CiA 301 checks on writes
(ranges, lengths, PDO mapping rules) and the side effects of special objects."""

from __future__ import annotations

import struct

from canopen import objectdictionary as cood

from .. import protocol as p
from .od import _STRUCT_CODES


class SdoAbort(Exception):
    def __init__(self, code: int):
        super().__init__(f"SDO abort 0x{code:08X}")
        self.code = code



class SdoServerMixin:
    """The SDO server of ``DriveNode`` (expedited and segmented, over the EDS objects)."""

    def _var(self, index: int, sub: int) -> cood.ODVariable:
        var = self._vars.get((index, sub))
        if var is None:
            if index not in self.od:
                raise SdoAbort(p.SDO_ABORT_NO_OBJECT)
            raise SdoAbort(p.SDO_ABORT_NO_SUBINDEX)
        return var

    def _sdo_reply(self, data: bytes) -> None:
        self._emit(self.sdo_tx, data)

    def _abort(self, index: int, sub: int, code: int) -> None:
        self._sdo = None
        self._sdo_reply(struct.pack("<BHBI", 0x80, index, sub, code))

    def _on_sdo(self, data: bytes) -> None:
        if len(data) != 8:
            # SDO frames are always 8 bytes; answer what can be answered
            self.malformed += 1
            if len(data) >= 4:
                index, sub = struct.unpack_from("<HB", data, 1)
                self._abort(index, sub, p.SDO_ABORT_COMMAND)
            return
        ccs = data[0] >> 5
        index, sub = struct.unpack_from("<HB", data, 1)
        try:
            if ccs == 1:
                self._sdo_download_initiate(data, index, sub)
            elif ccs == 2:
                self._sdo_upload_initiate(index, sub)
            elif ccs == 0:
                self._sdo_download_segment(data)
            elif ccs == 3:
                self._sdo_upload_segment(data)
            elif ccs == 4:
                self._sdo = None  # abort from the client: drop the transfer, no answer
            else:
                raise SdoAbort(p.SDO_ABORT_COMMAND)  # block transfers are not offered
        except SdoAbort as e:
            if self._sdo is not None and ccs in (0, 3):
                index, sub = self._sdo["index"], self._sdo["sub"]
            self._abort(index, sub, e.code)

    def _sdo_upload_initiate(self, index: int, sub: int) -> None:
        var = self._var(index, sub)
        if var.access_type == "wo":
            raise SdoAbort(p.SDO_ABORT_WRITE_ONLY)
        raw = var.encode_raw(self.values[(index, sub)])
        if len(raw) <= 4:
            cmd = 0x43 | ((4 - len(raw)) << 2)
            self._sdo_reply(struct.pack("<BHB", cmd, index, sub) + raw.ljust(4, b"\0"))
        else:
            self._sdo = {"kind": "upload", "index": index, "sub": sub, "data": raw, "pos": 0, "toggle": 0}
            self._sdo_reply(struct.pack("<BHBI", 0x41, index, sub, len(raw)))

    def _sdo_segment(self, kind: str, data: bytes) -> tuple[dict, int]:
        """The transfer under way (of ``kind``, upload or download) and this segment's toggle
        bit, or an abort: no such transfer, or the toggle did not alternate."""
        t = self._sdo
        if t is None or t["kind"] != kind:
            raise SdoAbort(p.SDO_ABORT_COMMAND)
        toggle = (data[0] >> 4) & 1
        if toggle != t["toggle"]:
            raise SdoAbort(p.SDO_ABORT_TOGGLE)
        return t, toggle

    def _sdo_upload_segment(self, data: bytes) -> None:
        t, toggle = self._sdo_segment("upload", data)
        chunk = t["data"][t["pos"]:t["pos"] + 7]
        t["pos"] += len(chunk)
        last = t["pos"] >= len(t["data"])
        cmd = (toggle << 4) | ((7 - len(chunk)) << 1) | (1 if last else 0)
        self._sdo_reply(bytes([cmd]) + chunk.ljust(7, b"\0"))
        t["toggle"] ^= 1
        if last:
            self._sdo = None

    def _sdo_download_initiate(self, data: bytes, index: int, sub: int) -> None:
        var = self._var(index, sub)
        if var.access_type in ("ro", "const"):
            raise SdoAbort(p.SDO_ABORT_READ_ONLY)
        cmd = data[0]
        expedited, size_given = bool(cmd & 0x02), bool(cmd & 0x01)
        if expedited:
            n = 4 - ((cmd >> 2) & 0x03) if size_given else 4
            self._write(var, bytes(data[4:4 + n]), size_given)
            self._sdo_reply(struct.pack("<BHBI", 0x60, index, sub, 0))
        else:
            size = struct.unpack_from("<I", data, 4)[0] if size_given else None
            self._sdo = {"kind": "download", "index": index, "sub": sub, "data": b"", "size": size, "toggle": 0}
            self._sdo_reply(struct.pack("<BHBI", 0x60, index, sub, 0))

    def _sdo_download_segment(self, data: bytes) -> None:
        t, toggle = self._sdo_segment("download", data)
        n = 7 - ((data[0] >> 1) & 0x07)
        t["data"] += bytes(data[1:1 + n])
        self._sdo_reply(bytes([0x20 | (toggle << 4)]) + bytes(7))
        t["toggle"] ^= 1
        if data[0] & 0x01:
            self._sdo = None
            if t["size"] is not None and t["size"] != len(t["data"]):
                raise SdoAbort(p.SDO_ABORT_LENGTH)
            self._write(self._var(t["index"], t["sub"]), t["data"], True)

    def _write(self, var: cood.ODVariable, raw: bytes, size_given: bool) -> None:
        """Decode, check and store one SDO download; side effects of special objects."""
        key = (var.index, var.subindex)
        if var.data_type in _STRUCT_CODES:
            need = struct.calcsize(_STRUCT_CODES[var.data_type])
            if size_given and len(raw) != need:
                raise SdoAbort(p.SDO_ABORT_LENGTH_HIGH if len(raw) > need else p.SDO_ABORT_LENGTH_LOW)
            raw = raw[:need]
            if len(raw) < need:
                raise SdoAbort(p.SDO_ABORT_LENGTH_LOW)
        value = var.decode_raw(raw)
        if var.min is not None and value < var.min or var.max is not None and value > var.max:
            raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
        index, sub = key
        if 0x1400 <= index <= 0x1BFF:
            self._check_pdo_write(index, sub, value)
        elif index == p.OD_MODES_OF_OPERATION:
            if value not in (0, p.MODE_CSP):
                raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
        elif index == p.OD_INTERPOLATION_PERIOD and sub == 1 and value == 0:
            raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
        if index == p.OD_CONTROLWORD:
            self._controlword(value)
            return
        self.values[key] = value
        if index == p.OD_MODES_OF_OPERATION:
            self._set_mode(value)
            self._update_statusword()
        elif index == p.OD_HEARTBEAT_TIME:
            self._schedule_heartbeat(self._clock())
        elif index in (p.OD_COB_ID_SYNC, p.OD_COB_ID_EMCY, p.OD_CYCLE_PERIOD, p.OD_INTERPOLATION_PERIOD) \
                or 0x1400 <= index <= 0x1BFF:
            self._rebuild()  # PDO channels, COB-IDs and the CSP period follow the objects

    def _check_pdo_write(self, index: int, sub: int, value: int) -> None:
        """CiA 301 rules for changing a PDO: mappings change only while the PDO is invalid and
        its count is 0, and a valid PDO's COB-ID cannot move."""
        is_map = index >= 0x1600 and (index < 0x1800 or index >= 0x1A00)
        comm = index - 0x200 if is_map else index
        cob = self.values[(comm, 1)]
        valid = not cob & p.COB_ID_INVALID
        if not is_map:
            if sub == 1 and valid and not value & p.COB_ID_INVALID and (value & 0x7FF) != (cob & 0x7FF):
                raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
            if sub == 2 and 241 <= value <= 251:
                raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
            return
        if valid:
            raise SdoAbort(p.SDO_ABORT_DEVICE_STATE)
        if sub == 0:
            if value > 8:
                raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
            bits = 0
            rx = index < 0x1800
            for s in range(1, value + 1):
                entry = self.values[(index, s)]
                k = (entry >> 16, (entry >> 8) & 0xFF)
                var = self._vars.get(k)
                if var is None or not var.pdo_mappable or var.data_type not in _STRUCT_CODES:
                    raise SdoAbort(p.SDO_ABORT_NOT_MAPPABLE)
                if (entry & 0xFF) != len(var):
                    raise SdoAbort(p.SDO_ABORT_NOT_MAPPABLE)
                if rx and var.access_type not in ("rw", "rww", "wo"):
                    raise SdoAbort(p.SDO_ABORT_NOT_MAPPABLE)
                bits += entry & 0xFF
            if bits > 64:
                raise SdoAbort(p.SDO_ABORT_PDO_LENGTH)
        elif self.values[(index, 0)] != 0:
            raise SdoAbort(p.SDO_ABORT_DEVICE_STATE)
