"""Ray queries into the scene: Embree tracing, light sampling and irradiance, visibility."""
