<!--
  zoneplate.xml: a non-power-of-two, high-frequency texture on a tilted plane.

  A 600x360 cosine zone plate (local frequency 0 at its centre to 0.45
  cycles/texel at its corners, close to Nyquist inside the texture already)
  on an emissive plane that recedes steeply to the right (wrap mode repeat
  beyond its edge): anisotropic footprints of every size and every orientation
  the rings take, on a texture whose pyramid levels are not powers of two
  (600x360, 300x180, 150x90, 75x45, 38x23, ...). A filter too small, too round
  or too lopsided shows as moiré rings.

  Parameters (-D key=value): filter_type (ewa), spp (1), res, res_y (256, 192),
  radius (0.8), max_eccentricity (8), max_minor_texels (1); see plane.xml.

  Run:  mi-ellipse compare scenes/zoneplate.xml -o out/zoneplate
  Texture: ../cache/textures/zoneplate.png, written by mi-ellipse (or `mi-ellipse textures`).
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
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 0, 0" target="0, 0, -1" up="0, 1, 0"/>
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

    <!-- 5 x 3 units (the texture's 600:360 aspect), turned 65 degrees about the
         vertical and tipped back 10 degrees, so that it runs from the left of
         the view into the distance on the right. -->
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="2.5" y="1.5"/>
            <rotate y="1" angle="65"/>
            <rotate x="1" angle="10"/>
            <translate x="-0.3" y="0" z="-3.6"/>
        </transform>
        <emitter type="area">
            <texture name="radiance" type="ellipse_bitmap">
                <string name="filename" value="../cache/textures/zoneplate.png"/>
                <string name="filter_type" value="$filter_type"/>
                <string name="kernel" value="$kernel"/>
                <float name="radius" value="$radius"/>
                <float name="max_eccentricity" value="$max_eccentricity"/>
                <float name="max_minor_texels" value="$max_minor_texels"/>
                <transform name="to_uv">
                    <scale x="1" y="1"/>
                </transform>
            </texture>
        </emitter>
    </shape>
</scene>
