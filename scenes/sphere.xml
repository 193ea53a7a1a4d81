<!-- Ground truth for SH irradiance: a diffuse sphere (albedo 0.8) lit only by an environment map.
     Direct lighting only (max_depth 2) and a convex shape, so each pixel's exact value is
     albedo/pi * E(n) with n its normal.  The envmap is hidden from the camera (background 0).
     Box reconstruction filter: a pixel is the plain average of its samples.  Substituted at load
     time: envmap (EXR path), spp, size.  Used by `shbake compare` (the default scene). -->
<scene version="3.0.0">
    <default name="envmap" value="env.exr"/>
    <default name="spp" value="256"/>
    <default name="size" value="128"/>

    <integrator type="path">
        <integer name="max_depth" value="2"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="34"/>
        <transform name="to_world">
            <lookat origin="0, 0.6, 3.6" target="0, 0, 0" up="0, 1, 0"/>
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
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.8"/>
        </bsdf>
    </shape>
</scene>
