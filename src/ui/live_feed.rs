//! The live feed of the connected lidar, owned by the workbench and lent read-only to every
//! panel ([`super::panel::PanelCtx::live`]): the latest revolutions, the lidar's health, the
//! ball's slice found in the newest revolution and the region of interest the search uses.
//! Panels draw it (Live scan) or reason from it (the Guide's checklist); only the workbench
//! writes it, as the devices report.

use std::collections::VecDeque;
use std::sync::Arc;

use super::settings::Settings;
use crate::device::source::{LidarHealth, Revolution};
use crate::solver::circle::Circle;
use crate::solver::sphere_find::{FindOptions, LiveCircle, Roi, live_circles};

/// The feed keeps a ball slice as "still seen" through this many revolutions without it (a
/// grazing slice the finder misses now and then): a second at 10 rev/s.
pub const BALL_HOLD_REVOLUTIONS: u64 = 10;

/// What the lidar has sent since connecting, and the ball found in it.
#[derive(Debug, Default)]
pub struct LiveFeed {
    /// The latest revolutions, oldest first.
    pub history: VecDeque<Arc<Revolution>>,
    /// Latest health figures of the lidar.
    pub health: Option<LidarHealth>,
    /// The ball's slice in the latest revolution, if one is seen.
    pub circle: Option<LiveCircle>,
    /// The region of interest (also used by the sphere search).
    pub roi: Option<Roi>,
    /// Revolutions received since connecting.
    pub revolutions_seen: u64,
    /// The newest revolution has not been searched for the ball yet.
    pub circle_stale: bool,
    /// The last ball slice seen and the revolution count when it was.
    pub last_ball: Option<(Circle, u64)>,
}

impl LiveFeed {
    /// Takes a new revolution (its ball slice is looked for once per frame, in
    /// [`LiveFeed::update_circle`], however many revolutions arrive meanwhile).
    pub fn push(&mut self, r: Arc<Revolution>, settings: &Settings) {
        let keep = if settings.live_decay {
            settings.live_history.clamp(1, 50)
        } else {
            1
        };
        self.history.push_back(r);
        while self.history.len() > keep {
            self.history.pop_front();
        }
        self.revolutions_seen += 1;
        self.circle_stale = true;
    }

    /// Looks for the ball's slice in the newest revolution if it has not been yet.
    pub fn update_circle(&mut self, radius_mm: f64) {
        if !self.circle_stale {
            return;
        }
        self.circle_stale = false;
        let opts = FindOptions {
            roi: self.roi,
            ..FindOptions::default()
        };
        self.circle = self
            .history
            .back()
            .and_then(|r| live_circles(&r.scan, radius_mm, &opts).into_iter().next());
        if let Some(c) = &self.circle {
            self.last_ball = Some((c.circle, self.revolutions_seen));
        }
    }

    /// The ball as last seen within [`BALL_HOLD_REVOLUTIONS`] (what the plots frame).
    #[must_use]
    pub fn framed_ball(&self) -> Option<Circle> {
        self.last_ball
            .filter(|(_, seen)| {
                self.revolutions_seen.saturating_sub(*seen) <= BALL_HOLD_REVOLUTIONS
            })
            .map(|(c, _)| c)
    }

    /// Forgets everything received (the region of interest stays: it is the user's).
    pub fn clear(&mut self) {
        self.history.clear();
        self.health = None;
        self.circle = None;
        self.revolutions_seen = 0;
        self.circle_stale = false;
        self.last_ball = None;
    }
}
