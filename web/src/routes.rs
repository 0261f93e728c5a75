//! The service's router: the REST routes of [`crate::service`], `/ws` of [`crate::foxglove`] and
//! the page of [`crate::page`], over one [`App`]; the JSON routes behind the `Origin` check of
//! [`crate::origin`]; over a virtual-time run, with the command refusal of
//! [`crate::virtual_time`].

use std::sync::Arc;

use axum::Router;
use axum::routing::get;

use crate::service::{App, api_routes, not_found};

impl App {
    /// The routes.
    pub fn router(self: &Arc<Self>) -> Router {
        let mut routes = api_routes()
            .route_layer(axum::middleware::from_fn_with_state(
                Arc::clone(self),
                crate::origin::check_origin,
            ))
            .route("/ws", get(crate::foxglove::ws));
        if self.config().virtual_time {
            routes = routes.route_layer(axum::middleware::from_fn_with_state(
                Arc::clone(self),
                crate::virtual_time::refuse_commands,
            ));
        }
        routes
            .merge(crate::page::routes())
            .fallback(not_found)
            .with_state(Arc::clone(self))
    }
}
