"""Fig. 4 (one stride of FMCH and nmF) and the nmF-vs-FMCH torque comparison."""

from _common import run

if __name__ == "__main__":
    run(["gaits"], __doc__)
