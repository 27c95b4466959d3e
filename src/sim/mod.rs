//! Seeded scene simulator: ray-cast lidar scans of a sphere and clutter at rail stops.
