"""End-effector descriptions. One dataclass per kind, chosen by the description's ``type`` key.

Today the cell has a suction tool. Spade and parallel-gripper tools of the later task programs are
reserved names: they are refused with a clear message until their model exists.
"""

from __future__ import annotations

from dataclasses import dataclass

from cell_core.description_reader import MappingReader


@dataclass(frozen=True)
class SuctionCupDescription:
    """A cylindrical extrusion ending in a compliant cup; the tool frame is at the cup lip.

    The tool frame's z axis points out of the cup (the approach direction), so a top-down pick
    has the tool z axis along world -z.
    """

    name: str
    extrusion_length_m: float
    extrusion_radius_m: float
    cup_height_m: float
    cup_diameter_m: float
    compliance_m: float
    max_holding_force_n: float
    seal_rim_fraction: float
    seal_max_tilt_deg: float

    kind = "suction"

    @property
    def cup_radius_m(self) -> float:
        return self.cup_diameter_m / 2.0

    @property
    def flange_to_tool_m(self) -> float:
        """Distance from the mounting flange to the tool frame (cup lip) along tool z."""
        return self.extrusion_length_m + self.cup_height_m


EndEffectorDescription = SuctionCupDescription

RESERVED_END_EFFECTOR_TYPES = ("spade", "parallel_gripper")


def parse_end_effector(name: str, reader: MappingReader) -> EndEffectorDescription:
    kind = reader.string("type", choices=("suction",) + RESERVED_END_EFFECTOR_TYPES)
    if kind in RESERVED_END_EFFECTOR_TYPES:
        raise reader.error("type", kind, "suction (the only end effector implemented so far)")
    description = SuctionCupDescription(
        name=name,
        extrusion_length_m=reader.number("extrusion_length_m", 0.0, 1.0),
        extrusion_radius_m=reader.number("extrusion_radius_m", 0.002, 0.1),
        cup_height_m=reader.number("cup_height_m", 0.002, 0.1),
        cup_diameter_m=reader.number("cup_diameter_m", 0.005, 0.2),
        compliance_m=reader.number("compliance_m", 0.0, 0.05),
        max_holding_force_n=reader.number("max_holding_force_n", 0.1, 5000.0),
        seal_rim_fraction=reader.number("seal_rim_fraction", 0.1, 1.0),
        seal_max_tilt_deg=reader.number("seal_max_tilt_deg", 0.0, 60.0),
    )
    reader.finish()
    return description
