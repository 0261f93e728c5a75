//! The design run in a build without the SDP solver: says what to install, exit 69.

use std::process::ExitCode;

use ncs_design::hinf::HinfDesignConfig;

use super::HinfArgs;

/// Refuses with [`ncs_design::SDP_UNAVAILABLE`] and exit 69 (`EX_UNAVAILABLE`).
pub(super) fn design_and_write(
    _args: &HinfArgs,
    _cfg: &HinfDesignConfig,
) -> Result<ExitCode, (u8, String)> {
    Err((
        crate::EX_UNAVAILABLE,
        ncs_design::SDP_UNAVAILABLE.to_string(),
    ))
}
