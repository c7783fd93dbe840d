"""The report's figures drawn on two cores (reports.figures.draw) are the
figures drawn one after another, in the order asked."""

import numpy as np

from reports import figures


def test_drawing_on_two_cores_gives_the_same_images_in_order():
    residuals = {f"{t}_residual_{w}": np.array([1e-3, 2e-3, 3e-3]) * (10 if w == "before" else 1)
                 for t in ("accel", "gyro") for w in ("before", "after")}
    other = {k: v * 2 for k, v in residuals.items()}
    jobs = [(figures.residual_bars, residuals), (figures.residual_bars, other), (figures.residual_bars, residuals)]
    drawn = figures.draw(jobs)
    assert drawn == [function(*args) for function, *args in jobs]
    assert drawn[0] == drawn[2] != drawn[1] and all(png.startswith(b"\x89PNG") for png in drawn)
