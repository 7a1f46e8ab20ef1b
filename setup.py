"""mi_ellipse: elliptical projection texture filtering for Mitsuba 3."""
from setuptools import setup

setup(
    name="mi_ellipse",
    version="0.1.0",
    description="Elliptical projection (EWA) texture filtering for Mitsuba 3 on Dr.Jit",
    python_requires=">=3.9",
    # The Mitsuba plugins live in the top-level plugins/ folder (one plugin per
    # module, as in Mitsuba) and are installed as the subpackage mi_ellipse.plugins.
    packages=["mi_ellipse", "mi_ellipse.bench", "mi_ellipse.plugins"],
    package_dir={"mi_ellipse": "mi_ellipse", "mi_ellipse.plugins": "plugins"},
    install_requires=[
        "mitsuba==3.9.1",         # the renderer we extend
        "drjit==1.5.0",           # its JIT compiler: the filter is Dr.Jit code
        "numpy>=1.24",            # texel loading, pyramid build, metrics
        "OpenEXR>=3.2",           # cached references and mip-mapped textures
        # The comparison/benchmark is the main job (`make demo`):
        "matplotlib>=3.7",        # figures: side by side, crops, heat maps, plot
        "flip-evaluator>=1.2",    # NVIDIA's FLIP perceptual error
        "tqdm>=4.60",             # progress bars for long renders
    ],
    extras_require={
        "test": ["pytest>=7", "pytest-xdist>=3", "hypothesis>=6"],  # runner, its workers, property tests
        # OpenImageIO's TextureSystem as a benchmark peer (oiio:default), maketx interop
        "oiio": ["openimageio>=3.2"],
    },
    entry_points={"console_scripts": ["mi-ellipse=mi_ellipse.bench.cli:main"]},
)
