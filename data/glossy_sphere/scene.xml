<scene version="3.0.0">
  <integrator type="path">
    <integer name="max_depth" value="4"/>
  </integrator>
  <shape type="ply" id="sphere">
    <string name="filename" value="meshes/sphere.ply"/>
    <boolean name="face_normals" value="true"/>
    <bsdf type="roughplastic">
      <string name="distribution" value="ggx"/>
      <float name="alpha" value="0.08"/>
      <rgb name="diffuse_reflectance" value="0.2, 0.3, 0.6"/>
    </bsdf>
  </shape>
  <shape type="ply" id="floor">
    <string name="filename" value="meshes/floor.ply"/>
    <boolean name="face_normals" value="true"/>
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.6, 0.6, 0.6"/>
    </bsdf>
  </shape>
  <shape type="ply" id="panel">
    <string name="filename" value="meshes/panel.ply"/>
    <boolean name="face_normals" value="true"/>
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0, 0, 0"/>
    </bsdf>
    <emitter type="area">
      <rgb name="radiance" value="20.0, 20.0, 20.0"/>
    </emitter>
  </shape>
  <emitter type="point" id="bulb">
    <point name="position" value="1.5, 1.5, 1.0"/>
    <rgb name="intensity" value="6.0, 6.0, 6.0"/>
  </emitter>
  <sensor type="perspective" id="cam0">
    <float name="fov" value="40"/>
    <string name="fov_axis" value="y"/>
    <transform name="to_world">
      <lookat origin="-1.4141327413103866, 0.9, 1.6852977748617517" target="0, 0, 0" up="0, 1, 0"/>
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="128"/>
      <integer name="height" value="128"/>
      <string name="pixel_format" value="rgb"/>
      <string name="component_format" value="float32"/>
      <rfilter type="box"/>
    </film>
  </sensor>
  <sensor type="perspective" id="cam1">
    <float name="fov" value="40"/>
    <string name="fov_axis" value="y"/>
    <transform name="to_world">
      <lookat origin="-0.5694018992255456, 0.9, 2.1250368178359507" target="0, 0, 0" up="0, 1, 0"/>
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="128"/>
      <integer name="height" value="128"/>
      <string name="pixel_format" value="rgb"/>
      <string name="component_format" value="float32"/>
      <rfilter type="box"/>
    </film>
  </sensor>
  <sensor type="perspective" id="cam2">
    <float name="fov" value="40"/>
    <string name="fov_axis" value="y"/>
    <transform name="to_world">
      <lookat origin="0.38202599086724676, 0.9, 2.1665770566268576" target="0, 0, 0" up="0, 1, 0"/>
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="128"/>
      <integer name="height" value="128"/>
      <string name="pixel_format" value="rgb"/>
      <string name="component_format" value="float32"/>
      <rfilter type="box"/>
    </film>
  </sensor>
  <sensor type="perspective" id="cam3">
    <float name="fov" value="40"/>
    <string name="fov_axis" value="y"/>
    <transform name="to_world">
      <lookat origin="1.2618681599723014, 0.9, 1.802134497435782" target="0, 0, 0" up="0, 1, 0"/>
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="128"/>
      <integer name="height" value="128"/>
      <string name="pixel_format" value="rgb"/>
      <string name="component_format" value="float32"/>
      <rfilter type="box"/>
    </film>
  </sensor>
</scene>
