"""ASAM OpenDRIVE road networks (.xodr, 1.4 and later), read with ``xml.etree`` (docs/worlds.md).

No PyPI reader was good enough: ``pyopendrive`` needs Python >= 3.12, ``pyxodr`` (last release 2023) reads
no road marks and no objects and offsets lanes geometrically instead of by ``t``. So this module parses the
file itself:

- reference lines: ``line``, ``arc``, ``spiral`` (curvature linear in s), ``poly3`` and ``paramPoly3``
  (``pRange`` ``arcLength`` or ``normalized``), sampled every ``SAMPLE_STEP_M`` of the road's s (plus every
  geometry, lane section, width and road mark start), s mapped to arc length exactly (Gauss-Legendre
  quadrature, Newton steps for the polynomial curves); elevation and superelevation are ignored (elements
  lie in the plane, like those of the other loaders);
- lanes: ``laneOffset``, lane sections, ``width`` records (cubic in ds, several per lane), left and right
  lanes; a lane's borders are the widths accumulated outward from the offset reference line;
- dividers: painted road marks on lane borders (``type`` not ``none``/``curb``/``grass``), attributes
  ``mark_type`` (Argoverse 2 style, e.g. ``DASHED_WHITE``, so the rest of the project reads them),
  ``odr_type`` and ``colour``; pieces that continue each other with the same mark are joined;
- boundaries: contours of the union of the carriageway lanes (``CARRIAGEWAY_TYPES``) of all roads,
  junction connecting roads included, so a kerb is drawn once, road ends inside junctions leave no seam,
  and where a sidewalk, border or curb lane is next to the carriageway its kerb edge is the boundary;
- ped crossings: ``<object type="crosswalk">`` outlines (``cornerLocal`` / ``cornerRoad``), else their
  ``length`` x ``width`` box around the object's position;
- lane centerlines: the midline of every lane of a ``DRIVING_TYPES`` type, in its direction of travel
  (right-hand traffic: right lanes along s, left lanes against it), with successors through lane links,
  road links and junction connections.

Geo-reference: the header's ``<geoReference>`` proj string through pyproj (vertical parts such as
``+geoidgrids`` dropped, as heights are), else ``DEFAULT_GEOREFERENCE``. The CARLA towns' own string is a
transverse Mercator at (0 deg, 0 deg): virtual places near the equator off Africa. What the file holds but
is not turned into elements is counted per reason in ``meta.skipped`` (``world stats`` prints it).
"""

from model.worlds.opendrive.convert import DEFAULT_GEOREFERENCE, DRIVING_TYPES, load_opendrive, opendrive_records
from model.worlds.opendrive.parse import Network, read_opendrive
from model.worlds.opendrive.reference import Geometry, cubic_at

__all__ = [
    "DEFAULT_GEOREFERENCE",
    "DRIVING_TYPES",
    "Geometry",
    "Network",
    "cubic_at",
    "load_opendrive",
    "opendrive_records",
    "read_opendrive",
]
