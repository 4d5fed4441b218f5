"""The one definition of the PC <-> PLC data: command, state and ring-buffer sample structs.

Both sides come from this table: the Python driver packs/unpacks with :data:`CMD`, :data:`STATE`
and :data:`SAMPLE` (``struct`` formats, little endian, no padding = TwinCAT ``pack_mode 1``),
and ``drivers/plc/ST_Hopper*.st``/``GVL_Hopper.st`` are generated from it
(``python -m hopper_rt.drivers.ads_layout --write``). A test parses the ST declarations and checks
that they agree with this table, field by field.

Units: SI at the actuator output. The PLC converts from and to its motor-side axes
(gear ratio 19, thesis 6.1.4: position_act = position_motor / 19, torque_act = torque_motor * 19)
so the conversion happens once, on the PLC side, and nowhere in Python.
"""

from __future__ import annotations

import struct
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Field", "Layout", "CMD", "STATE", "SAMPLE", "RING_SIZE", "GVL", "ST_TYPES",
           "st_declaration", "gvl_declaration"]

ST_TYPES = {"UDINT": "I", "UINT": "H", "USINT": "B", "BOOL": "?", "LREAL": "d", "DINT": "i"}
"""Structured-text type -> struct format character."""

RING_SIZE = 2000
"""Samples in the PLC's ring buffer (2 s at 1 kHz)."""

GVL = "GVL_Hopper"


@dataclass(frozen=True)
class Field:
    """One struct member."""

    name: str
    st_type: str
    doc: str


@dataclass(frozen=True)
class Layout:
    """A packed struct."""

    name: str
    fields: tuple[Field, ...]

    @property
    def struct(self) -> struct.Struct:
        """The ``struct.Struct`` (little endian, packed)."""
        return struct.Struct("<" + "".join(ST_TYPES[f.st_type] for f in self.fields))

    @property
    def size(self) -> int:
        """Size in bytes."""
        return self.struct.size

    def names(self) -> list[str]:
        """Field names in order."""
        return [f.name for f in self.fields]


CMD = Layout("ST_HopperCmd", (
    Field("nHeartbeat", "UDINT", "incremented by the PC every tick; the PLC watchdog watches it"),
    Field("bEnable", "BOOL", "drives enabled; a rising edge also re-arms a tripped watchdog"),
    Field("nMode", "USINT", "0 torque, 1 position"),
    Field("fTauHip", "LREAL", "hip torque set-point at the actuator output [N m]"),
    Field("fTauKnee", "LREAL", "knee torque set-point [N m]"),
    Field("fPosHip", "LREAL", "hip position set-point (mode 1) [rad]"),
    Field("fPosKnee", "LREAL", "knee position set-point (mode 1) [rad]"),
    Field("fTorqueLimit", "LREAL", "the PLC clamps both set-points to +-this [N m]"),
))

STATE = Layout("ST_HopperState", (
    Field("nCycle", "UDINT", "PLC task cycle counter (1 kHz): the measurement's sequence number"),
    Field("nHeartbeatEcho", "UDINT", "the last heartbeat the PLC saw"),
    Field("fPosHip", "LREAL", "hip angle at the actuator output [rad]"),
    Field("fPosKnee", "LREAL", "knee angle [rad]"),
    Field("fVelHip", "LREAL", "hip velocity [rad/s]"),
    Field("fVelKnee", "LREAL", "knee velocity [rad/s]"),
    Field("fTauHip", "LREAL", "hip torque at the output, from the drive [N m]"),
    Field("fTauKnee", "LREAL", "knee torque [N m]"),
    Field("nContact", "USINT", "foot switches, one bit each (3 switches)"),
    Field("bEstop", "BOOL", "e-stop input (TRUE = pressed)"),
    Field("bWatchdogTripped", "BOOL", "heartbeat watchdog tripped: 0 N m until re-enable"),
    Field("nDriveStatusHip", "UINT", "drive status word (0 = ok)"),
    Field("nDriveStatusKnee", "UINT", "drive status word (0 = ok)"),
    Field("nRingWrite", "UDINT", "samples written to the ring so far (index = n mod size)"),
))

SAMPLE = Layout("ST_HopperSample", (
    Field("nCycle", "UDINT", "PLC cycle of the sample"),
    Field("fPosHip", "LREAL", "[rad]"),
    Field("fPosKnee", "LREAL", "[rad]"),
    Field("fVelHip", "LREAL", "[rad/s]"),
    Field("fVelKnee", "LREAL", "[rad/s]"),
    Field("fTauHip", "LREAL", "applied [N m]"),
    Field("fTauKnee", "LREAL", "applied [N m]"),
    Field("nContact", "USINT", "switch bits"),
))


def st_declaration(layout: Layout) -> str:
    """The TwinCAT DUT declaration of ``layout``."""
    lines = ["{attribute 'pack_mode' := '1'}", f"TYPE {layout.name} :", "STRUCT"]
    for f in layout.fields:
        lines.append(f"    {f.name} : {f.st_type}; // {f.doc}")
    lines += ["END_STRUCT", "END_TYPE", ""]
    return "\n".join(lines)


def gvl_declaration() -> str:
    """The global variable list the PC reads and writes by handle."""
    return "\n".join([
        "{attribute 'qualified_only'}",
        f"VAR_GLOBAL // {GVL}",
        f"    stCmd : {CMD.name};      // written by the PC every tick",
        f"    stState : {STATE.name};  // read by the PC every tick",
        f"    aRing : ARRAY[0..{RING_SIZE - 1}] OF {SAMPLE.name}; // per-cycle samples",
        "    nWatchdogCycles : UDINT := 20; // heartbeat unchanged this long -> 0 N m, latched",
        "END_VAR", ""])


def _files() -> dict[str, str]:
    return {"ST_HopperCmd.st": st_declaration(CMD), "ST_HopperState.st": st_declaration(STATE),
            "ST_HopperSample.st": st_declaration(SAMPLE), "GVL_Hopper.st": gvl_declaration()}


if __name__ == "__main__":
    folder = Path(__file__).with_name("plc")
    if "--write" in sys.argv:
        for name, text in _files().items():
            (folder / name).write_text(text)
            print(f"wrote {folder / name}")
    else:
        for name, text in _files().items():
            print(f"// ---- {name}\n{text}")
