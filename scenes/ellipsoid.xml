<!-- Ground truth on a second convex shape: a diffuse sphere (albedo 0.6, 0.7, 0.8) of radius
     1.36648, seen from above and off-axis, its per-pixel normals from Mitsuba.  (It was written as
     a sphere scaled by (1.3, 0.65, 0.9) and rotated, to be an ellipsoid; Mitsuba's sphere takes
     no non-uniform scale: it warned and rendered this sphere, the one given here, so the stored
     references still hold.  A true ellipsoid needs a mesh.)  Direct lighting only (max_depth 2):
     each pixel is albedo/pi * E(n).  Substituted at load time: envmap, spp, size. -->
<scene version="3.0.0">
    <default name="envmap" value="env.exr"/>
    <default name="spp" value="256"/>
    <default name="size" value="128"/>

    <integrator type="path">
        <integer name="max_depth" value="2"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="38"/>
        <transform name="to_world">
            <lookat origin="0.4, 1.0, 3.6" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$size"/>
            <integer name="height" value="$size"/>
            <string name="pixel_format" value="rgba"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="envmap">
        <string name="filename" value="$envmap"/>
    </emitter>

    <shape type="sphere">
        <float name="radius" value="1.36648"/>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.6, 0.7, 0.8"/>
        </bsdf>
    </shape>
</scene>
