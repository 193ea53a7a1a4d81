<!-- The lighting a lat-long EXR describes, exactly as Mitsuba loads it from a file:
     an envmap emitter with to_world = identity (shbake's world frame).  Substitute the file at
     load time:  mi.load_file("scenes/envmap.xml", envmap="env.exr").
     tests/test_conventions.py::test_scene_file_envmap_matches_read_exr checks that shbake's
     reading and mapping of the same file give the same radiance. -->
<scene version="3.0.0">
    <default name="envmap" value="env.exr"/>
    <emitter type="envmap">
        <string name="filename" value="$envmap"/>
    </emitter>
</scene>
