"""The application: the btslip command line, the paper's reproduction, its report and figures."""
