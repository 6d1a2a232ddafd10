<scene version="3.0.0">
  <integrator type="direct">
    <integer name="emitter_samples" value="1" />
    <integer name="bsdf_samples" value="1" />
  </integrator>
  <shape type="ply" id="floor">
    <string name="filename" value="meshes/floor.ply" />
    <boolean name="face_normals" value="true" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.885809, 0.698859, 0.666422" />
    </bsdf>
  </shape>
  <shape type="ply" id="ceiling">
    <string name="filename" value="meshes/ceiling.ply" />
    <boolean name="face_normals" value="true" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.885809, 0.698859, 0.666422" />
    </bsdf>
  </shape>
  <shape type="ply" id="back_wall">
    <string name="filename" value="meshes/back_wall.ply" />
    <boolean name="face_normals" value="true" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.885809, 0.698859, 0.666422" />
    </bsdf>
  </shape>
  <shape type="ply" id="green_wall">
    <string name="filename" value="meshes/green_wall.ply" />
    <boolean name="face_normals" value="true" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.105421, 0.37798, 0.076425" />
    </bsdf>
  </shape>
  <shape type="ply" id="red_wall">
    <string name="filename" value="meshes/red_wall.ply" />
    <boolean name="face_normals" value="true" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.570068, 0.0430135, 0.0443706" />
    </bsdf>
  </shape>
  <shape type="ply" id="short_box">
    <string name="filename" value="meshes/short_box.ply" />
    <boolean name="face_normals" value="true" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.885809, 0.698859, 0.666422" />
    </bsdf>
  </shape>
  <shape type="ply" id="tall_box">
    <string name="filename" value="meshes/tall_box.ply" />
    <boolean name="face_normals" value="true" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0.885809, 0.698859, 0.666422" />
    </bsdf>
  </shape>
  <shape type="ply" id="ceiling_light">
    <string name="filename" value="meshes/ceiling_light.ply" />
    <boolean name="face_normals" value="true" />
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0, 0, 0" />
    </bsdf>
    <emitter type="area">
      <rgb name="radiance" value="18.387, 13.9873, 6.75357" />
    </emitter>
  </shape>
  <sensor type="perspective" id="cam0">
    <float name="fov" value="39.3077" />
    <string name="fov_axis" value="y" />
    <float name="near_clip" value="0.001" />
    <float name="far_clip" value="100" />
    <transform name="to_world">
      <lookat origin="0.0, 0.0, 3.9" target="0.0, 0.0, 0.0" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="256" />
      <integer name="height" value="256" />
      <rfilter type="box" />
    </film>
    <sampler type="independent">
      <integer name="sample_count" value="8" />
    </sampler>
  </sensor>
  <sensor type="perspective" id="cam1">
    <float name="fov" value="39.3077" />
    <string name="fov_axis" value="y" />
    <float name="near_clip" value="0.001" />
    <float name="far_clip" value="100" />
    <transform name="to_world">
      <lookat origin="0.9, 0.35, 3.7" target="0.0, -0.05, 0.0" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="256" />
      <integer name="height" value="256" />
      <rfilter type="box" />
    </film>
    <sampler type="independent">
      <integer name="sample_count" value="8" />
    </sampler>
  </sensor>
  <sensor type="perspective" id="cam2">
    <float name="fov" value="39.3077" />
    <string name="fov_axis" value="y" />
    <float name="near_clip" value="0.001" />
    <float name="far_clip" value="100" />
    <transform name="to_world">
      <lookat origin="-0.85, -0.3, 3.7" target="0.0, 0.05, 0.0" up="0, 1, 0" />
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="256" />
      <integer name="height" value="256" />
      <rfilter type="box" />
    </film>
    <sampler type="independent">
      <integer name="sample_count" value="8" />
    </sampler>
  </sensor>
</scene>
