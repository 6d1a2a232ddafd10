"""What a training loop uses: the Dataset, its batch loaders, reselection, Mitsuba."""
