//! The service's router: the REST routes of [`crate::service`], `/ws` of [`crate::foxglove`] and
//! the page of [`crate::page`], over one [`App`].

use std::sync::Arc;

use axum::Router;
use axum::routing::get;

use crate::service::{App, api_routes, not_found};

impl App {
    /// The routes.
    pub fn router(self: &Arc<Self>) -> Router {
        api_routes()
            .route("/ws", get(crate::foxglove::ws))
            .merge(crate::page::routes())
            .fallback(not_found)
            .with_state(Arc::clone(self))
    }
}
