"""Scene readers: YAML, NeRF ``transforms.json`` and Mitsuba 3 XML, and what they share."""
