"""The training side's named choices, importable without torch (the command line offers them)."""

#: Which observations are served their observed radiance rather than their denoised value
#: (:mod:`.sample_table`): ``"none"``; ``"highlights"``; ``"view_dependent"`` (the default),
#: every highlight and every observation of an object the per-view detail stage found
#: view-dependent; ``"all"``.
OBSERVED_TARGETS = ("none", "highlights", "view_dependent", "all")

#: How a ray's samples cover its pixel (:class:`~.mitsuba_rays.MitsubaRays`'s
#: ``pixel_filter``): an observed target's over the pixel's square, or every target's on the
#: one ray through its point.
PIXEL_FILTERS = ("box", "point")
