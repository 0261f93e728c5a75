//! A user-space network emulator with netem's semantics: the impairment engine and the relay daemon.
#![forbid(unsafe_code)]
