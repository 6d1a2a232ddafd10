# A textured scene as Mitsuba XML (wood and stripe bitmaps, a checkerboard box, a plain ball;
# path traced, 8 spp noisy and 1024 spp references), written by scripts/render_textured.py
mitsuba: ../data/textured/scene.xml
images: ../data/textured/images/{name}.exr
references: ../data/textured/reference/{name}.exr
