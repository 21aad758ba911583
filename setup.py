"""Packaging for the trust-seeking robot toolkit (Xu, McGill 2016)."""

from setuptools import find_packages, setup

setup(
    name="trust-seeking-robots",
    version="0.1.0",
    description=(
        "OPTIMo trust inference, ranking statistics, APEX, TACtiC and a boundary-tracking "
        "robot stack after Xu, 'Efficient Collaboration with Trust-Seeking Robots' (2016)"
    ),
    python_requires=">=3.10",
    packages=find_packages(include=["optimo*", "apex*", "tactic*", "tracker*", "hardware*",
                                    "datasets*", "analysis*"]),
    install_requires=[
        "numpy>=1.24",
        "scipy>=1.15",  # L-BFGS-B without shared state: restarts run side by side
        "numba>=0.61",  # compiled loops of the histogram backend (optimo.compiled)
        "pandas>=2.0",
        "statsmodels>=0.14",
        "filterpy>=1.4.5",
        "matplotlib>=3.7",
        "opencv-python-headless>=4.8,<6",
        "pymavlink>=2.4",
        "tqdm>=4.60",
        "joblib>=1.3",  # users of a cohort fit in parallel processes
        "threadpoolctl>=3.1",  # one BLAS thread per study task: equal results for any --jobs
    ],
    extras_require={
        "test": ["pytest>=7", "pytest-xdist>=3.5", "hypothesis>=6", "scikit-posthocs>=0.9",
                 "ruff>=0.17,<0.18"],
        # trustseek replicate --scheduler: the same tasks on a Dask cluster
        "dask": ["distributed>=2024.1"],
    },
    entry_points={"console_scripts": ["trustseek=analysis.cli:main"]},
)
