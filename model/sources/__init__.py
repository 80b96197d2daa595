"""Readers of external map formats (OpenStreetMap, ...) into plain lon/lat records."""
