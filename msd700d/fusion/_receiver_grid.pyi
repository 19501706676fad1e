# Type stub for the optional compiled grid arithmetic (_receiver_grid.c); the numpy
# fallbacks (receiver_model.grid_predict_py, grid_innovation_py, grid_update_py) have the
# same signatures, and so has receiver_model.dr_check_step_py.
from array import array

import numpy as np

def grid_predict(
    st: np.ndarray,
    pbb: np.ndarray,
    pba: np.ndarray,
    paa: np.ndarray,
    qb: np.ndarray,
    phi: np.ndarray | None,
    var: float,
    qa: float,
) -> None: ...
def grid_innovation(
    s: np.ndarray, pbb: np.ndarray, pba: np.ndarray, paa: np.ndarray, qw: np.ndarray, var: float
) -> None: ...
def grid_update(
    st: np.ndarray,
    pbb: np.ndarray,
    pba: np.ndarray,
    paa: np.ndarray,
    s: np.ndarray,
    log_s: np.ndarray | None,
    loglik: np.ndarray,
    rx: float,
    ry: float,
    score: bool,
    cap: float,
) -> None: ...
def dr_check_step(
    st: array[float],
    predict: bool,
    phi: float,
    dx: float,
    dy: float,
    grow: float,
    qa: float,
    d_scale: float,
    d_heading: float,
    w: float,
    rx: float,
    ry: float,
) -> None: ...
