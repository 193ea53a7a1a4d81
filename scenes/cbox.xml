<!-- A Cornell-box-like room for scene probes: coloured walls (red left, green right), white
     floor, ceiling and back wall, open towards +z, lit only by a small square area light under the
     ceiling.  Interreflections included (max_depth 8 by default).  Probes are baked inside it
     (shbake probe / shbake grid) and checked against Mitsuba's own cosine-weighted estimate of
     E(x, n) in tests/test_probe.py.  Substituted at load time: spp, size, max_depth. -->
<scene version="3.0.0">
    <default name="spp" value="256"/>
    <default name="size" value="64"/>
    <default name="max_depth" value="8"/>
    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, 3.9" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$size"/><integer name="height" value="$size"/>
            <string name="pixel_format" value="rgba"/><rfilter type="box"/>
        </film>
    </sensor>

    <!-- floor, ceiling, back wall: white; left: red; right: green (a 2×2×2 box, open at +z) -->
    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.73, 0.73, 0.70"/></bsdf>
    <bsdf type="diffuse" id="red"><rgb name="reflectance" value="0.63, 0.065, 0.05"/></bsdf>
    <bsdf type="diffuse" id="green"><rgb name="reflectance" value="0.14, 0.45, 0.091"/></bsdf>
    <shape type="rectangle"><ref id="white"/>
        <transform name="to_world"><rotate x="1" angle="-90"/><translate y="-1"/></transform></shape>
    <shape type="rectangle"><ref id="white"/>
        <transform name="to_world"><rotate x="1" angle="90"/><translate y="1"/></transform></shape>
    <shape type="rectangle"><ref id="white"/>
        <transform name="to_world"><translate z="-1"/></transform></shape>
    <shape type="rectangle"><ref id="red"/>
        <transform name="to_world"><rotate y="1" angle="90"/><translate x="-1"/></transform></shape>
    <shape type="rectangle"><ref id="green"/>
        <transform name="to_world"><rotate y="1" angle="-90"/><translate x="1"/></transform></shape>
    <!-- the small area light: a 0.5×0.5 square just below the ceiling, facing down -->
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.25" y="0.25"/><rotate x="1" angle="90"/><translate y="0.99"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="17, 12, 4"/></emitter>
    </shape>
</scene>
