"""Where the simulated vehicle is on Earth: home, NED <-> WGS-84, magnetic field, atmosphere.

Home defaults to PX4's SITL home (SIH_LOC_LAT0/LON0, Gazebo's default world: Zurich, 488 m).
The magnetic field there is PX4 v1.15.4's own world magnetic model table
(src/lib/world_magnetic_model/geo_magnetic_tables.hpp, WMM-2020 at 2024.07, bilinear
interpolation as geo_mag_declination.cpp does it), so EKF2's field-strength and inclination
checks see the field they expect. NED metres map to latitude/longitude by the flat-earth
(equirectangular) approximation, accurate to millimetres over a lab or a field.
The atmosphere is the ISA troposphere (15 degC, 1013.25 hPa at sea level, -6.5 K/km).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_M = 6_378_137.0
ISA_P0_PA = 101_325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_G_M_S2 = 9.80665
ISA_R_J_KG_K = 287.05287
ISA_EXP = ISA_G_M_S2 / (ISA_R_J_KG_K * ISA_LAPSE_K_M)  # 5.2559


@dataclass(frozen=True)
class Home:
    """Origin of the local NED frame and the Earth's magnetic field there."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0  # above mean sea level
    mag_declination_rad: float = 0.058476  # east of true north (PX4's table at the default home)
    mag_inclination_rad: float = 1.102170  # below the horizontal
    mag_strength_gauss: float = 0.482237

    def validate(self) -> "Home":
        if not (-89.0 <= self.lat_deg <= 89.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"home latitude/longitude out of range: {self.lat_deg}, {self.lon_deg}")
        if not (math.isfinite(self.alt_m) and -400.0 <= self.alt_m <= 9000.0):
            raise ValueError(f"home altitude must be in [-400, 9000] m, got {self.alt_m!r}")
        if not (0.05 <= self.mag_strength_gauss <= 1.0):
            raise ValueError(f"magnetic field strength must be 0.05..1 gauss, got {self.mag_strength_gauss!r}")
        return self

    def mag_field_ned_gauss(self) -> np.ndarray:
        """The Earth's field in NED (gauss): horizontal part towards magnetic north, down positive."""
        h = self.mag_strength_gauss * math.cos(self.mag_inclination_rad)
        return np.array([h * math.cos(self.mag_declination_rad), h * math.sin(self.mag_declination_rad),
                         self.mag_strength_gauss * math.sin(self.mag_inclination_rad)])

    def lat_lon_alt(self, pos_ned_m) -> tuple[float, float, float]:
        """(latitude deg, longitude deg, altitude m AMSL) of a NED position (m) from home."""
        n, e, d = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
        lat = self.lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_m - d


def isa_pressure_pa(alt_m: float) -> float:
    """Static pressure (Pa) at altitude alt_m AMSL, ISA troposphere."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * alt_m / ISA_T0_K) ** ISA_EXP


def isa_temperature_c(alt_m: float) -> float:
    """Air temperature (degC) at altitude alt_m AMSL, ISA troposphere."""
    return ISA_T0_K - ISA_LAPSE_K_M * alt_m - 273.15


def isa_altitude_m(pressure_pa: float) -> float:
    """Pressure altitude (m) for a static pressure (Pa): the inverse of isa_pressure_pa."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXP))
