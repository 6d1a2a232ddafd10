# Diffuse still life (area and point lights), by scripts/render_still_life.py
luminance_scale: 1.0
objects:
- {name: floor, mesh: ../data/still_life/meshes/floor.ply}
- {name: wall, mesh: ../data/still_life/meshes/wall.ply}
- {name: ball, mesh: ../data/still_life/meshes/ball.ply}
- {name: block, mesh: ../data/still_life/meshes/block.ply}
- {name: pillar, mesh: ../data/still_life/meshes/pillar.ply}
lights:
- name: panel
  type: area
  mesh: ../data/still_life/meshes/panel.ply
  radiance: [12.0, 12.0, 11.0]
- name: bulb
  type: point
  position: [-1.6, 1.8, 1.4]
  intensity: [4.0, 3.6, 3.0]
cameras:
  convention: mitsuba
  list:
  - name: cam0
    image: ../data/still_life/images/cam0.exr
    reference: ../data/still_life/reference/cam0.exr
    to_world:
    - [-0.7071068, 0.2134697, 0.6741148, -2.1213202]
    - [0.0, 0.9533422, -0.3018917, 1.3]
    - [-0.7071068, -0.2134697, -0.6741148, 1.9213203]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 45.0
  - name: cam1
    image: ../data/still_life/images/cam1.exr
    reference: ../data/still_life/reference/cam1.exr
    to_world:
    - [-0.9659259, 0.0781353, 0.2467431, -0.7764571]
    - [0.0, 0.9533423, -0.3018917, 1.3]
    - [-0.258819, -0.291605, -0.9208579, 2.6977775]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 45.0
  - name: cam2
    image: ../data/still_life/images/cam2.exr
    reference: ../data/still_life/reference/cam2.exr
    to_world:
    - [-0.9659259, -0.0781353, -0.2467431, 0.7764571]
    - [0.0, 0.9533423, -0.3018917, 1.3]
    - [0.258819, -0.291605, -0.9208579, 2.6977775]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 45.0
  - name: cam3
    image: ../data/still_life/images/cam3.exr
    reference: ../data/still_life/reference/cam3.exr
    to_world:
    - [-0.7660444, -0.1940522, -0.6127965, 1.9283628]
    - [0.0, 0.9533422, -0.3018917, 1.3]
    - [0.6427876, -0.2312624, -0.7303025, 2.0981333]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 45.0
