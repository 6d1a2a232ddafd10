<scene version="3.0.0">
    <!-- A Cornell box written the way published Mitsuba scenes are: millimetres, OBJ meshes
         without ids, BSDFs and the emitter declared once and attached by <ref>, sensors
         without ids, the parts in included fragments. Images: scripts/render_mitsuba_cbox.py
         (rendered at res=96). -->
    <default name="spp" value="8"/>
    <default name="res" value="256"/>
    <default name="integrator" value="direct"/>

    <integrator type="$integrator"/>

    <include filename="fragments/sensors.xml"/>
    <include filename="fragments/bsdfs.xml"/>

    <emitter type="area" id="area-emitter">
        <rgb name="radiance" value="18.387, 13.9873, 6.75357"/>
    </emitter>

    <shape type="obj">
        <string name="filename" value="meshes/cbox_luminaire.obj"/>
        <ref id="light"/>
        <ref id="area-emitter"/>
    </shape>

    <include filename="fragments/shapes.xml"/>
</scene>
