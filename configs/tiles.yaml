# A second textured scene as Mitsuba XML (tiles, glyphs, bricks, a checkerboard box and a plain
# column; path traced, 8 spp noisy and 1024 spp references), written by scripts/render_tiles.py
# after the per-view stage's thresholds were fixed
mitsuba: ../data/tiles/scene.xml
images: ../data/tiles/images/{name}.exr
references: ../data/tiles/reference/{name}.exr
