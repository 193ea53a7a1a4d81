<!-- scenes/cbox.xml with a small diffuse sphere (albedo 0.8, radius 0.1) at (0.3, -0.1, 0.2),
     seen close up: the ground truth for shading an object from a probe grid baked in the empty
     room (tests/test_probe.py).  The sphere is small, convex and far from the floor, so the light
     it receives is the room's light: the floor it shadows lights its own underside, and at this
     size and height that costs < 1 % (at radius 0.15, 0.3 above the floor it was 5 %).
     Same parameters as cbox.xml. -->
<scene version="3.0.0">
    <default name="spp" value="256"/>
    <default name="size" value="64"/>
    <default name="max_depth" value="8"/>
    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="14"/>
        <transform name="to_world"><lookat origin="0.3, 0.15, 1.35" target="0.3, -0.1, 0.2" up="0, 1, 0"/></transform>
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
    <shape type="sphere">
        <point name="center" x="0.3" y="-0.1" z="0.2"/>
        <float name="radius" value="0.1"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8"/></bsdf>
    </shape>
</scene>
