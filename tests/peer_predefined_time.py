"""The predefined-time functions of the public peer scripts, transcribed for the tests.

Source: https://github.com/esjimenezro/predefined-time-stability (commit 67f0242), MIT License,
Copyright (c) 2018 Esteban Jimenez Rodriguez. The bodies below are those of

- ``EJC/simulation_fo.py``: ``predefined1`` (exponential), ``predefined2`` (arctan),
  ``predefined3`` (rational), ``predefined4`` (incomplete Gamma);
- ``TAC/simulation_TAC.py``: ``predefined`` (the Aldana-Lopez class, with ``Tc = 1``);
- ``EJC/solver.py`` and ``TAC/solver.py``: ``odd_pow`` and ``vec_pow``, which they call,

with the in-function imports moved to the top of this file and ``sol.`` dropped. The
functions return the vector field ``-Phi(|x|) sign(x)``.

Permission is hereby granted, free of charge, to any person obtaining a copy of this software
and associated documentation files (the "Software"), to deal in the Software without
restriction, including without limitation the rights to use, copy, modify, merge, publish,
distribute, sublicense, and/or sell copies of the Software, and to permit persons to whom the
Software is furnished to do so, subject to the following conditions: The above copyright
notice and this permission notice shall be included in all copies or substantial portions of
the Software. THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND.
"""

import numpy as np
from scipy.special import gamma


def odd_pow(x, q):
    return (np.abs(x) ** q) * np.sign(x)


def vec_pow(x, q):
    if np.array([np.linalg.norm(x, axis=0) == 0]).any():
        return np.zeros(np.size(x))
    else:
        return np.array(x) * np.linalg.norm(x, axis=0) ** (q - 1)


def predefined1(x, q, Tc):
    return -1 / (q * Tc) * np.exp(np.abs(x) ** q) * odd_pow(x, 1 - q)


def predefined2(x, q, Tc):
    return -np.pi / (2 * q * Tc) * (odd_pow(x, 1 + q) + odd_pow(x, 1 - q))


def predefined3(x, q, a, Tc):
    return -1 / (a * q * Tc) * (np.abs(x) ** q + a) ** 2 * odd_pow(x, 1 - q)


def predefined4(x, q, a, Tc):
    return -gamma(a) / (q * Tc) * np.exp(np.abs(x) ** q) * odd_pow(x, 1 - a * q)


def predefined(x, a, b, p, q, k):
    mp, mq = (1 - k * p) / (q - p), (k * q - 1) / (q - p)
    g = gamma(mp) * gamma(mq) / ((a**k) * gamma(k) * (q - p)) * (a / b) ** mp
    return g * vec_pow(a * vec_pow(x, p) + b * vec_pow(x, q), k)
