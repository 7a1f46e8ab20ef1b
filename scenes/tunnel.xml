<!--
  tunnel.xml: the inside of a long checkerboard cylinder, seen down its axis.

  Two ways to the same texture coordinates: the cylinder's own (u, v)
  (projection=uv: u = angle / 2pi, v = height, uv partials from ray
  differentials) or ellipse_bitmap's cylinder projection of the hit position
  (projection=cylinder, analytic Jacobian), placed by projection_transform =
  the shape's own to_world, so that both give the same image (u differs by
  half a turn = 4 whole tiles). Looking down the axis, footprints stretch
  towards the vanishing point from every direction, so the ellipse's major
  axis takes every orientation in one image (the plane only has those near
  vertical), and u wraps around the seam at angle 0.

  Parameters (-D key=value): filter_type (ewa), spp (1), res, res_y (256, 192),
  radius (0.8), max_eccentricity (8), max_minor_texels (1), see plane.xml;
  projection uv|cylinder (uv). Mitsuba's bitmap (the benchmark's baseline and
  reference) always uses the shape's uv, which is the same mapping.

  Run:  mi-ellipse compare scenes/tunnel.xml -o out/tunnel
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
    <default name="projection" value="uv"/>

    <integrator type="ellipse_path">
        <integer name="max_depth" value="1"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="60"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0.25, -0.2, 0" target="0.1, -0.05, -10" up="0, 1, 0"/>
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

    <!-- Radius 1, 200 long, normals inward so that the inner wall emits.
         8 checker tiles around (128 checks), 254.6 along: square checks. -->
    <shape type="cylinder">
        <point name="p0" x="0" y="0" z="0.5"/>
        <point name="p1" x="0" y="0" z="-200"/>
        <float name="radius" value="1"/>
        <boolean name="flip_normals" value="true"/>
        <emitter type="area">
            <texture name="radiance" type="ellipse_bitmap">
                <string name="filename" value="../cache/textures/checker.png"/>
                <string name="filter_type" value="$filter_type"/>
                <string name="kernel" value="$kernel"/>
                <float name="radius" value="$radius"/>
                <float name="max_eccentricity" value="$max_eccentricity"/>
                <float name="max_minor_texels" value="$max_minor_texels"/>
                <string name="projection" value="$projection"/>
                <!-- The cylinder's to_world (p0, p1, radius above). -->
                <transform name="projection_transform">
                    <matrix value="1 0 0 0  0 -1 0 0  0 0 -200.5 0.5  0 0 0 1"/>
                </transform>
                <transform name="to_uv">
                    <scale x="8" y="254.6"/>
                </transform>
            </texture>
        </emitter>
    </shape>
</scene>
