<!-- Ground truth on a second convex shape: a tilted diffuse ellipsoid (albedo 0.6, 0.7, 0.8), a
     sphere scaled by (1.3, 0.65, 0.9) and rotated, so its normals are not those of a sphere and
     the per-pixel normals must come from Mitsuba.  Direct lighting only (max_depth 2): each
     pixel is albedo/pi * E(n).  Substituted at load time: envmap, spp, size. -->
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
        <transform name="to_world">
            <scale x="1.3" y="0.65" z="0.9"/>
            <rotate x="1" y="0.5" z="0.2" angle="35"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.6, 0.7, 0.8"/>
        </bsdf>
    </shape>
</scene>
