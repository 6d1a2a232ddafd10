# Glossy sphere (roughplastic GGX 0.08), written by scripts/render_glossy_sphere.py
luminance_scale: 1.0
objects:
- {name: sphere, mesh: ../data/glossy_sphere/meshes/sphere.ply}
- {name: floor, mesh: ../data/glossy_sphere/meshes/floor.ply}
lights:
- name: panel
  type: area
  mesh: ../data/glossy_sphere/meshes/panel.ply
  radiance: [20.0, 20.0, 20.0]
- name: bulb
  type: point
  position: [1.5, 1.5, 1.0]
  intensity: [6.0, 6.0, 6.0]
cameras:
  convention: mitsuba
  list:
  - name: cam0
    image: ../data/glossy_sphere/images/cam0.exr
    reference: ../data/glossy_sphere/reference/cam0.exr
    to_world:
    - [-0.7660444, 0.2433805, 0.5949302, -1.4141327]
    - [0.0, 0.925547, -0.3786329, 0.9]
    - [-0.6427876, -0.2900496, -0.7090101, 1.6852977]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 40.0
  - name: cam1
    image: ../data/glossy_sphere/images/cam1.exr
    reference: ../data/glossy_sphere/reference/cam1.exr
    to_world:
    - [-0.9659259, 0.0979974, 0.2395492, -0.5694019]
    - [0.0, 0.9255471, -0.3786329, 0.9]
    - [-0.2588191, -0.3657313, -0.8940098, 2.1250367]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 40.0
  - name: cam2
    image: ../data/glossy_sphere/images/cam2.exr
    reference: ../data/glossy_sphere/reference/cam2.exr
    to_world:
    - [-0.9848077, -0.0657489, -0.1607195, 0.382026]
    - [0.0, 0.9255469, -0.3786328, 0.9]
    - [0.1736482, -0.3728805, -0.9114858, 2.1665771]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 40.0
  - name: cam3
    image: ../data/glossy_sphere/images/cam3.exr
    reference: ../data/glossy_sphere/reference/cam3.exr
    to_world:
    - [-0.8191521, -0.2171749, -0.5308719, 1.2618681]
    - [0.0, 0.9255469, -0.3786328, 0.9]
    - [0.5735765, -0.3101578, -0.7581636, 1.8021345]
    - [0.0, 0.0, 0.0, 1.0]
    fov_y: 40.0
