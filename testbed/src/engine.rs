//! The discrete-event engine that drives the cores in virtual time.
