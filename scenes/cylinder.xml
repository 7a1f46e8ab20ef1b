<!--
  cylinder.xml: a coarse, faceted cylinder (24 flat sides) with a fine checker,
  uv either from the mesh (interpolated per-vertex uv, Jacobian from each
  facet's plane) or from ellipse_bitmap's analytic cylinder projection.

  Emissive, seen directly (max_depth 1), box pixel filter, like plane.xml. The
  mesh's vertex uv are the cylinder projection at the vertices, so the two
  parametrisations agree at the vertices and differ inside facets (the mesh's
  u is linear in the facet's chord, the projection's in the angle).

  Parameters (-D key=value):
    projection        uv|cylinder  (uv; `cylinder` needs a reference that uses
                      the projection too: python -m mi_ellipse.bench_projection)
    filter_type       nearest|bilinear|trilinear|anisotropic|ewa  (ewa)
    spp, res, res_y, radius, max_eccentricity, max_minor_texels: see plane.xml

  Run:  mi-ellipse compare scenes/cylinder.xml -o out/cylinder
        mi-ellipse render scenes/cylinder.xml -D projection=cylinder -o out/cyl.png
  Mesh: meshes/cylinder24.obj (python -m mi_ellipse.meshes writes it).
  Texture: ../cache/textures/checker.png, written by mi-ellipse (or `mi-ellipse textures`).
-->
<scene version="3.0.0">
    <default name="projection" value="uv"/>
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
        <float name="fov" value="28"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, -7, 4.5" target="0, 0, 1.3" up="0, 0, 1"/>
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

    <!-- Radius 1, axis z, z in [0, 3] (the mesh is z in [0, 1], scaled). -->
    <shape type="obj">
        <string name="filename" value="meshes/cylinder24.obj"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale x="1" y="1" z="3"/>
        </transform>
        <emitter type="area">
            <texture name="radiance" type="ellipse_bitmap">
                <string name="filename" value="../cache/textures/checker.png"/>
                <string name="filter_type" value="$filter_type"/>
                <string name="kernel" value="$kernel"/>
                <string name="projection" value="$projection"/>
                <float name="radius" value="$radius"/>
                <float name="max_eccentricity" value="$max_eccentricity"/>
                <float name="max_minor_texels" value="$max_minor_texels"/>
                <!-- The projection's frame is the cylinder's: v = z / 3 over its height. -->
                <transform name="projection_transform">
                    <scale x="1" y="1" z="3"/>
                </transform>
                <!-- 96 checks around, 24 up: 2-4 pixels per check at 256 px, fewer at the sides. -->
                <transform name="to_uv">
                    <scale x="6" y="3"/>
                </transform>
            </texture>
        </emitter>
    </shape>
</scene>
