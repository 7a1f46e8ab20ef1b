<!--
  plane.xml: an emissive checkerboard plane running to the horizon, the seed's case.

  The plane is an `area` emitter whose radiance is the texture, seen directly
  (max_depth 1): the image is noise-free apart from pixel sampling, so every
  difference between methods is texture filtering. Box pixel filter by default
  (a pixel is the mean radiance over its square); -D rfilter=gaussian gives
  Mitsuba's default film. Texel ≈ 0.01 world units; the nearest rows
  see ~1.3 texels per pixel (near field), the horizon row thousands.

  Textured with `ellipse_bitmap` and rendered with `ellipse_path` (mi_ellipse);
  plane_builtin.xml is the same scene with Mitsuba's own `bitmap` and `path`
  (mi_ellipse.scenes.builtin_twin() derives one from the other; a test checks).

  Parameters (-D key=value):
    filter_type       nearest|bilinear|trilinear|anisotropic|ewa  (ewa)
    spp               samples per pixel                             (1)
    rfilter           the film's pixel filter: box|gaussian|tent|...  (box)
    kernel            ewa's kernel: film (the film's) | gaussian      (film)
    res, res_y        film width, height; mi-ellipse sets res_y = 3/4 res
                      when only res is given                        (256, 192)
    radius            EWA footprint radius in pixels                (0.8)
    max_eccentricity  clamp of major/minor radius                   (8)
    max_minor_texels  texels on the minor radius before a coarser level (1)
    (the last three: ellipse_bitmap's defaults; tests/test_cli.py checks that
    they agree)

  Run:  mi-ellipse render scenes/plane.xml -D filter_type=ewa -o out/plane.png
        mi-ellipse compare scenes/plane.xml -o out
  Texture: ../cache/textures/checker.png, written by mi-ellipse (or `mi-ellipse textures`).
-->
<scene version="3.0.0">
    <default name="filter_type" value="ewa"/>
    <default name="spp" value="1"/>
    <default name="rfilter" value="box"/>
    <default name="kernel" value="film"/>
    <default name="res" value="256"/>
    <default name="res_y" value="192"/>
    <default name="radius" value="0.8"/>
    <default name="max_eccentricity" value="8"/>
    <default name="max_minor_texels" value="1"/>

    <integrator type="ellipse_path">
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
            <texture name="radiance" type="ellipse_bitmap">
                <string name="filename" value="../cache/textures/checker.png"/>
                <string name="filter_type" value="$filter_type"/>
                <string name="kernel" value="$kernel"/>
                <float name="radius" value="$radius"/>
                <float name="max_eccentricity" value="$max_eccentricity"/>
                <float name="max_minor_texels" value="$max_minor_texels"/>
                <transform name="to_uv">
                    <scale x="781.25" y="781.25"/>
                </transform>
            </texture>
        </emitter>
    </shape>
</scene>
