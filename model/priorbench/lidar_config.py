"""Every number of the LiDAR simulator (docs/priorbench.md, "LiDAR simulator", explains
each one and where the default comes from)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

WEATHER_MODES = ("clear", "rain", "fog")


@dataclass(frozen=True)
class WeatherParams:
    """What one weather mode does to the returns."""

    dropout: float  # probability that a return is lost, at any range
    extinction_per_m: float  # Beer-Lambert alpha: a return at range r survives with exp(-2 alpha r)
    intensity_noise: float  # extra Gaussian sd added to the intensity
    range_noise_m: float  # extra Gaussian sd of the range (added in quadrature to the sensor's)
    intensity_scale: float  # wet or hazy surfaces send less light back
    clutter_fraction: float  # fraction of rays that return from a droplet near the sensor instead
    clutter_max_range_m: float  # droplet returns lie between min_range_m and this


CLEAR = WeatherParams(0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
# Rain: a few percent of returns lost plus mild attenuation; wet asphalt and paint reflect less, the spray
# gives returns within a few metres.
RAIN = WeatherParams(0.08, 0.004, 0.06, 0.02, 0.75, 0.004, 6.0)
# Fog, visibility about 150 m (alpha = 3 / visibility): far returns die out, dense clutter near the sensor.
FOG = WeatherParams(0.04, 0.02, 0.04, 0.03, 0.85, 0.02, 10.0)


@dataclass(frozen=True)
class LidarConfig:
    """A 32-beam spinning LiDAR on the roof (HDL-32E-like vertical field) over a flat ground with curbs."""

    # --- sensor geometry
    sensor_height_m: float = 1.8
    num_beams: int = 32
    elevation_max_deg: float = 10.0
    elevation_min_deg: float = -30.0
    # 0.27 deg -> 1333 azimuth steps; 23 of the 32 beams reach the ground within range: ~30k returns.
    azimuth_res_deg: float = 0.27
    max_range_m: float = 80.0
    min_range_m: float = 1.0
    range_noise_m: float = 0.02  # the HDL-32E's stated accuracy is about 2 cm
    # --- the ground
    curb_height_m: float = 0.12  # sidewalk side of a boundary raised by this (real curbs: 10-15 cm)
    sidewalk_max_m: float = 15.0  # raised plane only this far beyond a boundary; farther: ground level
    paint_width_m: float = 0.15
    double_line_spacing_m: float = 0.25  # centre to centre of the two lines of a double divider
    dash_length_m: float = 3.0  # dashed dividers: 3 m painted, 9 m gap (US 10 ft / 30 ft)
    dash_gap_m: float = 9.0
    paint_raster_m: float = 0.05  # cell of the per-frame paint raster
    curb_raster_m: float = 0.5  # cell of the per-frame nearest-boundary raster
    # --- intensity: calibrated reflectivity in [0, 1] per material, relative sd, residual range falloff
    reflectivity_asphalt: float = 0.08
    reflectivity_paint: float = 0.65
    reflectivity_crossing: float = 0.6
    reflectivity_sidewalk: float = 0.18
    reflectivity_curb: float = 0.25
    reflectivity_vehicle: float = 0.3
    reflectivity_pedestrian: float = 0.2
    reflectivity_bus: float = 0.35
    reflectivity_other: float = 0.45
    reflectivity_clutter: float = 0.03
    reflectivity_rel_sd: float = 0.15
    intensity_range_falloff: float = 0.25  # intensity x (1 - falloff * range / max_range)
    # --- weather
    weather: str = "clear"
    clear: WeatherParams = field(default=CLEAR)
    rain: WeatherParams = field(default=RAIN)
    fog: WeatherParams = field(default=FOG)

    def __post_init__(self) -> None:
        if self.weather not in WEATHER_MODES:
            raise ValueError(f"weather must be one of {WEATHER_MODES}, not {self.weather!r}")
        if self.num_beams < 1 or self.azimuth_res_deg <= 0:
            raise ValueError("num_beams must be >= 1 and azimuth_res_deg > 0")
        if not self.elevation_min_deg <= self.elevation_max_deg:
            raise ValueError("elevation_min_deg must be <= elevation_max_deg")
        if not 0.0 <= self.curb_height_m < self.sensor_height_m:
            raise ValueError("curb_height_m must be in [0, sensor_height_m)")
        if not 0.0 < self.min_range_m < self.max_range_m:
            raise ValueError("need 0 < min_range_m < max_range_m")

    @property
    def weather_params(self) -> WeatherParams:
        p: WeatherParams = getattr(self, self.weather)
        return p

    @property
    def azimuth_steps(self) -> int:
        return max(1, round(360.0 / self.azimuth_res_deg))

    @property
    def ground_radius_m(self) -> float:
        """Farthest horizontal distance of a ground (or raised-plane) return: rasters cover this disc."""
        r = 0.0
        for e in self.elevations_deg():
            if e < 0.0:
                down = math.radians(-e)
                r = max(r, min(self.max_range_m * math.cos(down), self.sensor_height_m / math.tan(down)))
        return r

    def elevations_deg(self) -> list[float]:
        if self.num_beams == 1:
            return [self.elevation_min_deg]
        step = (self.elevation_max_deg - self.elevation_min_deg) / (self.num_beams - 1)
        return [self.elevation_max_deg - i * step for i in range(self.num_beams)]
