"""Every number of the LiDAR simulator (docs/priorbench.md, "LiDAR simulator", explains
each one and where the default comes from).

The default is an Argoverse-2-like roof rig: two stacked 32-beam units with the VLP-32C's vertical field
(64 beams together) spinning at 10 Hz, and every frame accumulates its last ``sweeps`` sweeps (MapTR's and
nuScenes' LiDAR pipelines) with a time-lag channel. ``lidar_preset("hdl32")`` is the earlier single 32-beam
HDL-32E-like unit, one sweep per frame (builds of format version 1)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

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


# The VLP-32C's 32 laser elevations (degrees, top first): +15 to -25, densest (1/3 degree) around -1.
VLP32C_ELEVATIONS_DEG = (
    15.0, 10.333, 7.0, 4.667, 3.333, 2.333, 1.667, 1.333, 1.0, 0.667, 0.333, 0.0, -0.333, -0.667, -1.0, -1.333,
    -1.667, -2.0, -2.333, -2.667, -3.0, -3.333, -3.667, -4.0, -4.667, -5.333, -6.148, -7.254, -8.843, -11.31,
    -15.639, -25.0,
)  # fmt: skip
BEAM_PATTERNS = ("vlp32c", "uniform")


@dataclass(frozen=True)
class LidarConfig:
    """A roof LiDAR rig of one or more identical spinning units over a flat ground with curbs, and how many of
    its sweeps a frame accumulates."""

    name: str = "av2"
    # --- sensor geometry. Units are stacked: one entry per unit in ``unit_heights_m`` (top unit first) and
    # ``unit_azimuth_offsets_deg`` (the units spin independently: a phase offset of half a step interleaves them).
    unit_heights_m: tuple[float, ...] = (1.95, 1.80)
    unit_azimuth_offsets_deg: tuple[float, ...] = (0.0, 0.2)
    beam_pattern: str = "vlp32c"  # per unit: the VLP-32C's elevations, or "uniform" (num_beams from max to min)
    num_beams: int = 32  # uniform pattern only
    elevation_max_deg: float = 10.0  # uniform pattern only
    elevation_min_deg: float = -30.0  # uniform pattern only
    # 0.4 deg (900 steps a turn): the VLP-32C's step at 20 Hz; at 10 Hz it fires every 0.2 deg. Every other
    # column keeps a frame of 5 sweeps near the 50 ms budget and a frame near 0.6 MB; along a ring at 30 m the
    # returns are still 0.21 m apart, under the mapper's 0.5 m pillars. azimuth_res_deg=0.2: the full density.
    azimuth_res_deg: float = 0.4
    max_range_m: float = 80.0
    min_range_m: float = 1.0
    range_noise_m: float = 0.03  # the VLP-32C's stated accuracy is about 3 cm
    # --- accumulation: the frame's sweep and the sweeps - 1 before it, rate_hz apart, at the trip's own poses
    # of those times, carried into the frame's ego frame; each point keeps its time lag (s, 0 = newest sweep).
    rate_hz: float = 10.0
    sweeps: int = 5
    # The accumulated cloud keeps one point per voxel of this edge (the newest one); 0 keeps every point.
    voxel_m: float = 0.1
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
        if self.beam_pattern not in BEAM_PATTERNS:
            raise ValueError(f"beam_pattern must be one of {BEAM_PATTERNS}, not {self.beam_pattern!r}")
        if self.num_beams < 1 or self.azimuth_res_deg <= 0:
            raise ValueError("num_beams must be >= 1 and azimuth_res_deg > 0")
        if not self.elevation_min_deg <= self.elevation_max_deg:
            raise ValueError("elevation_min_deg must be <= elevation_max_deg")
        if not self.unit_heights_m or len(self.unit_heights_m) != len(self.unit_azimuth_offsets_deg):
            raise ValueError("unit_heights_m and unit_azimuth_offsets_deg need one entry per unit (at least one)")
        if not 0.0 <= self.curb_height_m < min(self.unit_heights_m):
            raise ValueError("curb_height_m must be in [0, the lowest unit's height)")
        if self.sweeps < 1 or self.rate_hz <= 0 or self.voxel_m < 0:
            raise ValueError("need sweeps >= 1, rate_hz > 0 and voxel_m >= 0")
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
    def num_units(self) -> int:
        return len(self.unit_heights_m)

    @property
    def beams_per_unit(self) -> int:
        return len(self.elevations_deg())

    @property
    def total_beams(self) -> int:
        return self.num_units * self.beams_per_unit

    @property
    def sensor_height_m(self) -> float:
        """The top unit's height (shadow geometry of the evaluation subsets)."""
        return max(self.unit_heights_m)

    @property
    def lags_s(self) -> tuple[float, ...]:
        """Time lag of each accumulated sweep, newest first (seconds)."""
        return tuple(k / self.rate_hz for k in range(self.sweeps))

    @property
    def ground_radius_m(self) -> float:
        """Farthest horizontal distance of a ground (or raised-plane) return: rasters cover this disc."""
        r = 0.0
        for h in self.unit_heights_m:
            for e in self.elevations_deg():
                if e < 0.0:
                    down = math.radians(-e)
                    r = max(r, min(self.max_range_m * math.cos(down), h / math.tan(down)))
        return r

    def elevations_deg(self) -> list[float]:
        """One unit's beam elevations, top beam first."""
        if self.beam_pattern == "vlp32c":
            return list(VLP32C_ELEVATIONS_DEG)
        if self.num_beams == 1:
            return [self.elevation_min_deg]
        step = (self.elevation_max_deg - self.elevation_min_deg) / (self.num_beams - 1)
        return [self.elevation_max_deg - i * step for i in range(self.num_beams)]

    def manifest(self) -> dict[str, object]:
        """What the build manifest records about the sensor (beside the full config)."""
        return {
            "name": self.name,
            "units": self.num_units,
            "beams_per_unit": self.beams_per_unit,
            "beams": self.total_beams,
            "beam_pattern": self.beam_pattern,
            "unit_heights_m": list(self.unit_heights_m),
            "azimuth_res_deg": self.azimuth_res_deg,
            "rate_hz": self.rate_hz,
            "sweeps_accumulated": self.sweeps,
            "lags_s": [round(v, 6) for v in self.lags_s],
            "voxel_m": self.voxel_m,
        }


# The single 32-beam unit of format version 1 (HDL-32E-like: uniform +10 to -30 deg, 0.27 deg azimuth steps
# -> ~30k returns a sweep), one sweep per frame, no downsampling.
HDL32 = LidarConfig(
    name="hdl32", unit_heights_m=(1.8,), unit_azimuth_offsets_deg=(0.0,), beam_pattern="uniform",
    azimuth_res_deg=0.27, range_noise_m=0.02, sweeps=1, voxel_m=0.0,
)  # fmt: skip
LIDAR_PRESETS = {"av2": LidarConfig(), "hdl32": HDL32}


def lidar_preset(name: str, **changes: object) -> LidarConfig:
    """A named sensor (``av2``: the default rig; ``hdl32``: one 32-beam unit, one sweep), with ``changes``."""
    if name not in LIDAR_PRESETS:
        raise ValueError(f"unknown LiDAR preset {name!r}; expected one of {sorted(LIDAR_PRESETS)}")
    return replace(LIDAR_PRESETS[name], **changes)  # type: ignore[arg-type]
