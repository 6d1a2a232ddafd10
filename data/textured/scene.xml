<scene version="3.0.0">
  <default name="res" value="192" />
  <integrator type="path">
    <integer name="max_depth" value="4" />
  </integrator>
  <shape type="obj">
    <string name="filename" value="meshes/floor.obj" />
    <bsdf type="diffuse">
      <texture type="bitmap" name="reflectance">
        <string name="filename" value="textures/wood.png" />
        <transform name="to_uv">
          <scale x="1.5" y="1.5" />
        </transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="obj">
    <string name="filename" value="meshes/wall.obj" />
    <bsdf type="diffuse">
      <texture type="bitmap" name="reflectance">
        <string name="filename" value="textures/stripes.png" />
        <transform name="to_uv">
          <scale x="1.0" y="1.0" />
        </transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="obj">
    <string name="filename" value="meshes/box.obj" />
    <bsdf type="diffuse">
      <texture type="checkerboard" name="reflectance">
        <rgb name="color0" value="0.75, 0.7, 0.2" />
        <rgb name="color1" value="0.1, 0.25, 0.15" />
        <transform name="to_uv">
          <scale x="4" y="4" />
        </transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="ply">
    <string name="filename" value="meshes/ball.ply" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.6, 0.55, 0.5" />
    </bsdf>
  </shape>
  <shape type="obj">
    <string name="filename" value="meshes/light.obj" />
    <emitter type="area">
      <rgb name="radiance" value="9, 8.5, 8" />
    </emitter>
  </shape>
  <emitter type="point">
    <point name="position" x="1.4" y="1.6" z="1.2" />
    <rgb name="intensity" value="2.5, 2.5, 2.5" />
  </emitter>
  <sensor type="perspective">
    <float name="fov" value="45.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="0.0, 1.2, 3.2" target="0.0, 0.45, 0.0" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="45.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="1.9, 1.5, 2.6" target="0.0, 0.45, 0.0" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="45.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="-1.9, 1.4, 2.7" target="0.0, 0.45, 0.0" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="45.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="0.9, 2.4, 2.4" target="0.0, 0.45, 0.0" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="45.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="-0.8, 0.7, 3.0" target="0.0, 0.45, 0.0" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
</scene>
