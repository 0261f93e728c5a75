//! The experiment file: schema, defaults and validation with errors that name file, key and expectation.
#![forbid(unsafe_code)]
