<!--
  mirror.xml: a mirror sphere on the checkerboard floor of plane.xml.

  The floor is seen directly and in a perfect mirror (`conductor`, material
  none); in the sphere the floor is minified strongly and its footprints come
  from ray differentials carried through the specular bounce (ellipse_path),
  not from the camera alone. max_depth 2: camera -> mirror -> floor emission.
  The floor does not reflect (black diffuse), so the image stays noise-free
  apart from pixel sampling.

  Parameters (-D key=value): filter_type (ewa), spp (1), res, res_y (256, 192),
  radius (0.8), max_eccentricity (8), max_minor_texels (1); see plane.xml.

  Run:  mi-ellipse compare scenes/mirror.xml -o out/mirror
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
        <integer name="max_depth" value="2"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="45"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 2.4, 0" target="0, 0.8, -4" up="0, 1, 0"/>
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

    <shape type="sphere">
        <point name="center" x="0" y="1" z="-4"/>
        <float name="radius" value="1"/>
        <bsdf type="conductor">
            <string name="material" value="none"/>
        </bsdf>
    </shape>

    <!-- The floor of plane.xml. -->
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="1000"/>
            <rotate x="1" angle="-90"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0"/>
        </bsdf>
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
