"""Treloar's classical rubber data (1944): uniaxial, equibiaxial and pure-shear tension of vulcanised natural rubber.

Treloar, L. R. G. (1944), "Stress-strain data for vulcanised rubber under various types of deformation",
Trans. Faraday Soc. 40:59-70 (reprinted Rubber Chem. Technol. 17(4):813-825). The points are the digitised curves
distributed with HyperData.jl (github.com/Aminofa70/HyperData.jl, ``TestData_Treloar/treloar-uni.txt`` and
``treloar-equibi.txt`` at commit 9d9da416, ``src/data/TestData_Treloar/treloar-shear.txt`` at commit f9648c09),
which cites the data through Anssari-Benam's compilation; stretch ``lambda_1`` and nominal stress in MPa. The
unstretched point ``(1, 0)`` of each file is left out. Ogden (1972, Proc. R. Soc. A 326:565) fitted his 3-term law
to these experiments: :data:`OGDEN_1972`.
"""

from __future__ import annotations

import numpy as np

#: ``{test: (stretch (k,), nominal stress (k,) MPa)}`` in the form :func:`msmtn_mj.rubber.fit` takes.
TRELOAR_1944 = {
    "uniaxial": (
        np.array(
            [
                1.276383313,
                1.424443738,
                1.641479641,
                1.917708905,
                2.19392854,
                2.450401009,
                3.081674899,
                3.673492967,
                4.147059107,
                4.877193996,
                5.43978125,
                5.884020296,
                6.239604094,
                6.535936763,
                6.733735787,
                7.000539172,
                7.227867479,
                7.287580755,
                7.406506648,
                7.584568133,
                7.683766115,
            ]
        ),
        np.array(
            [
                0.193128035,
                0.298472851,
                0.38032243,
                0.485559962,
                0.584938126,
                0.666754695,
                0.842007535,
                1.005574651,
                1.204397001,
                1.543629589,
                1.918158673,
                2.269349321,
                2.667489179,
                3.007084882,
                3.381919314,
                3.75083661,
                4.096349449,
                4.436143216,
                4.811043669,
                5.174175872,
                5.543233463,
            ]
        ),
    ),
    "equibiaxial": (
        np.array(
            [
                1.29642895,
                1.701048497,
                1.967418619,
                2.519877146,
                3.102009378,
                3.526299067,
                3.911229215,
                4.197587206,
                4.434562838,
                4.632140416,
            ]
        ),
        np.array(
            [
                0.392330006,
                0.632225693,
                0.737471477,
                0.947946539,
                1.216990514,
                1.42757286,
                1.685063153,
                1.954354706,
                2.17095322,
                2.411022212,
            ]
        ),
    ),
    "pure_shear": (
        np.array(
            [
                1.464053609,
                1.868576875,
                2.381560325,
                3.012786074,
                3.506031984,
                4.028807179,
                4.443237727,
                4.788567632,
                5.035306124,
            ]
        ),
        np.array(
            [
                0.403908445,
                0.585210463,
                0.772281068,
                0.918237073,
                1.09360545,
                1.239652234,
                1.450242834,
                1.608156899,
                1.766153491,
            ]
        ),
    ),
}

#: Ogden's (1972) 3-term constants for Treloar's rubber, in MPa: ``(mu (3,), alpha (3,))``.
OGDEN_1972 = ((0.63, 0.0012, -0.01), (1.3, 5.0, -2.0))
