<scene version="3.0.0">
  <default name="res" value="160" />
  <integrator type="path">
    <integer name="max_depth" value="4" />
  </integrator>
  <shape type="obj">
    <string name="filename" value="meshes/floor.obj" />
    <bsdf type="diffuse">
      <texture type="bitmap" name="reflectance">
        <string name="filename" value="textures/tiles.png" />
        <transform name="to_uv">
          <scale x="1.0" y="1.0" />
        </transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="obj">
    <string name="filename" value="meshes/wall.obj" />
    <bsdf type="diffuse">
      <texture type="bitmap" name="reflectance">
        <string name="filename" value="textures/glyphs.png" />
        <transform name="to_uv">
          <scale x="1.0" y="1.0" />
        </transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="obj">
    <string name="filename" value="meshes/bricks.obj" />
    <bsdf type="diffuse">
      <texture type="bitmap" name="reflectance">
        <string name="filename" value="textures/bricks.png" />
        <transform name="to_uv">
          <scale x="1.0" y="1.0" />
        </transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="obj">
    <string name="filename" value="meshes/checker.obj" />
    <bsdf type="diffuse">
      <texture type="checkerboard" name="reflectance">
        <rgb name="color0" value="0.2, 0.5, 0.7" />
        <rgb name="color1" value="0.8, 0.75, 0.6" />
        <transform name="to_uv">
          <scale x="6" y="6" />
        </transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="ply">
    <string name="filename" value="meshes/column.ply" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.5, 0.6, 0.45" />
    </bsdf>
    <boolean name="face_normals" value="true" />
  </shape>
  <shape type="obj">
    <string name="filename" value="meshes/light.obj" />
    <emitter type="area">
      <rgb name="radiance" value="12, 11.5, 11" />
    </emitter>
  </shape>
  <emitter type="point">
    <point name="position" x="-1.3" y="1.8" z="1.4" />
    <rgb name="intensity" value="3, 2.9, 2.7" />
  </emitter>
  <sensor type="perspective">
    <float name="fov" value="48.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="0.3, 1.0, 3.0" target="0.0, 0.4, -0.1" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="48.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="2.2, 1.3, 2.0" target="0.0, 0.4, -0.1" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="48.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="-2.0, 1.6, 2.2" target="0.0, 0.4, -0.1" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="48.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="0.6, 2.6, 2.0" target="0.0, 0.4, -0.1" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="48.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="-0.9, 0.8, 2.9" target="0.0, 0.4, -0.1" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
  <sensor type="perspective">
    <float name="fov" value="48.0" />
    <string name="fov_axis" value="y" />
    <transform name="to_world">
      <lookat origin="1.2, 0.7, 2.8" target="0.0, 0.4, -0.1" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$res" />
      <integer name="height" value="$res" />
      <rfilter type="box" />
    </film>
  </sensor>
</scene>
