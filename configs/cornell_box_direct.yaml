# Mitsuba 3 Cornell box (direct integrator, 8 spp noisy, 1024 spp reference), written by scripts/render_cornell_box.py
luminance_scale: 1.0
objects:
- {name: floor, mesh: ../data/cornell_box_direct/meshes/floor.ply}
- {name: ceiling, mesh: ../data/cornell_box_direct/meshes/ceiling.ply}
- {name: back_wall, mesh: ../data/cornell_box_direct/meshes/back_wall.ply}
- {name: green_wall, mesh: ../data/cornell_box_direct/meshes/green_wall.ply}
- {name: red_wall, mesh: ../data/cornell_box_direct/meshes/red_wall.ply}
- {name: short_box, mesh: ../data/cornell_box_direct/meshes/short_box.ply}
- {name: tall_box, mesh: ../data/cornell_box_direct/meshes/tall_box.ply}
lights:
- name: ceiling_light
  type: area
  mesh: ../data/cornell_box_direct/meshes/ceiling_light.ply
  radiance: [18.387, 13.9873, 6.75357]
  two_sided: false
  occluder: true
cameras:
  convention: mitsuba
  list:
  - name: cam0
    image: ../data/cornell_box_direct/images/cam0.exr
    reference: ../data/cornell_box_direct/reference/cam0.exr
    to_world:
    - [-1.0, 0.0, 0.0, 0.0]
    - [0.0, 0.9999999, 0.0, 0.0]
    - [0.0, 0.0, -0.9999999, 3.9000001]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 39.3077
  - name: cam1
    image: ../data/cornell_box_direct/images/cam1.exr
    reference: ../data/cornell_box_direct/reference/cam1.exr
    to_world:
    - [-0.9716676, -0.0246917, -0.2350582, 0.9]
    - [0.0, 0.9945279, -0.1044703, 0.35]
    - [0.2363516, -0.1015104, -0.9663506, 3.7]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 39.3077
  - name: cam2
    image: ../data/cornell_box_direct/images/cam2.exr
    reference: ../data/cornell_box_direct/reference/cam2.exr
    to_world:
    - [-0.9746127, -0.0205546, 0.222952, -0.85]
    - [0.0, 0.9957772, 0.0918038, -0.3]
    - [-0.2238975, 0.0894731, -0.9704971, 3.7]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 39.3077
