//! Run reports: summary metrics and plots from a run directory.
