<!--
  plane_builtin.xml: plane.xml with Mitsuba's own `bitmap` texture and `path`
  integrator: pixel-identical geometry, camera, film and texture mapping
  (tests/test_cli.py checks it equals mi_ellipse.scenes.builtin_twin(plane.xml)).
  It is the baseline: 1 spp shows the aliasing, many spp converge to the
  box-filtered image (the benchmark's reference).

  Parameters (-D key=value):
    filter_type  nearest|bilinear        (bilinear)
    spp          samples per pixel       (1)
    res, res_y   film width, height; mi-ellipse sets res_y = 3/4 res
                 when only res is given  (256, 192)

  Run:  mi-ellipse render scenes/plane_builtin.xml -D spp=64 -o out/plane_64spp.png
        (or plain Mitsuba, after `mi-ellipse textures`:
         mitsuba -m llvm_ad_rgb -D spp=64 scenes/plane_builtin.xml)
-->
<scene version="3.0.0">
    <default name="filter_type" value="bilinear"/>
    <default name="spp" value="1"/>
    <default name="rfilter" value="box"/>
    <default name="res" value="256"/>
    <default name="res_y" value="192"/>

    <integrator type="path">
        <integer name="max_depth" value="1"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="45"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 1, 0" target="0, -0.15, -5" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res_y"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="$rfilter"/>
        </film>
    </sensor>

    <!-- [-1000, 1000]² in the y = 0 plane, facing up; 781.25 checker tiles of 2.56 units. -->
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="1000"/>
            <rotate x="1" angle="-90"/>
        </transform>
        <emitter type="area">
            <texture name="radiance" type="bitmap">
                <string name="filename" value="../cache/textures/checker.png"/>
                <string name="filter_type" value="$filter_type"/>
                <transform name="to_uv">
                    <scale x="781.25" y="781.25"/>
                </transform>
            </texture>
        </emitter>
    </shape>
</scene>
