//! The gateway's iceoryx2 ports, one per route, each typed by its topic's frame (iceoryx2
//! checks the type by name) behind an object-safe trait, so that the gateway's loops see a
//! list of routes and not ten frame types.

use pp_runtime::Result;
use pp_runtime::ipc::{FramePublisher, FrameSubscriber, Ipc};
use pp_runtime::task::Wakes;
use shared_types::names::Topic;
use shared_types::{
    ActionFrame, Heartbeat, KeypointFrame, RobotState, SafetyVerdict, ServiceId, StereoFrame,
    TargetCommand, bytes_of, bytes_of_mut,
};

use crate::link::Payload;
use crate::translate::{Carried, Keys, Localize, Refused};

/// A local topic the gateway sends to a peer.
pub trait Outbound {
    /// Makes the topic's frames wake the gateway's loop with `wake`.
    fn attach<'i>(&'i self, wakes: &mut Wakes<'i, usize>, wake: usize);
    /// Hands each frame received since the last call to `send` (its bytes and its publisher's
    /// epoch), skipping those that `here` says were not published on this host.
    fn drain(
        &self,
        here: &dyn Fn(ServiceId) -> bool,
        send: &mut dyn FnMut(&[u8], u64),
    ) -> Result<usize>;
}

impl<T: Carried> Outbound for FrameSubscriber<T> {
    fn attach<'i>(&'i self, wakes: &mut Wakes<'i, usize>, wake: usize) {
        wakes.frames(self, wake);
    }

    fn drain(
        &self,
        here: &dyn Fn(ServiceId) -> bool,
        send: &mut dyn FnMut(&[u8], u64),
    ) -> Result<usize> {
        FrameSubscriber::drain(self, |f| {
            if f.sent_from_here(here) {
                send(bytes_of(f), f.epoch());
            }
        })
    }
}

/// What became of a peer's frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivered {
    /// Published here; the publisher's epoch.
    Published(u64),
    Refused(Refused),
    /// Not the size of this topic's frame.
    WrongSize,
}

/// A local topic the gateway publishes a peer's frames on.
pub trait Inbound<P: Payload> {
    /// Copies the frame into a loaned sample, moves it onto this host's clock and publishes
    /// it; a frame refused is never sent.
    fn deliver(
        &self,
        payload: &P,
        l: &mut Localize<'_>,
        keys: &Keys,
        from_host: &dyn Fn(ServiceId) -> bool,
    ) -> Result<Delivered>;
}

impl<T: Carried, P: Payload> Inbound<P> for FramePublisher<T> {
    fn deliver(
        &self,
        payload: &P,
        l: &mut Localize<'_>,
        keys: &Keys,
        from_host: &dyn Fn(ServiceId) -> bool,
    ) -> Result<Delivered> {
        if payload.size() != size_of::<T>() {
            return Ok(Delivered::WrongSize);
        }
        let mut outcome = Delivered::WrongSize;
        self.publish_in_place(|frame| {
            if !payload.read_into(bytes_of_mut(frame)) {
                return false;
            }
            // The peer's epoch, for the gateway's count of restarts, before it is mapped.
            let epoch = frame.epoch();
            match frame.make_local(l, keys, from_host) {
                Ok(()) => {
                    outcome = Delivered::Published(epoch);
                    true
                }
                Err(r) => {
                    outcome = Delivered::Refused(r);
                    false
                }
            }
        })?;
        Ok(outcome)
    }
}

/// The subscriber of `topic`, typed by its frame.
pub fn outbound(ipc: &Ipc, topic: Topic) -> Result<Box<dyn Outbound>> {
    Ok(match topic {
        Topic::Stereo | Topic::SimStereo => Box::new(ipc.subscriber_as::<StereoFrame>(topic)?),
        Topic::RobotState | Topic::SimRobotState => {
            Box::new(ipc.subscriber_as::<RobotState>(topic)?)
        }
        Topic::Keypoints => Box::new(ipc.subscriber_as::<KeypointFrame>(topic)?),
        Topic::Action => Box::new(ipc.subscriber_as::<ActionFrame>(topic)?),
        Topic::Target | Topic::SimCommand => Box::new(ipc.subscriber_as::<TargetCommand>(topic)?),
        Topic::Verdict => Box::new(ipc.subscriber_as::<SafetyVerdict>(topic)?),
        Topic::Heartbeat => Box::new(ipc.subscriber_as::<Heartbeat>(topic)?),
    })
}

/// The publisher of `topic`, typed by its frame.
pub fn inbound<P: Payload>(ipc: &Ipc, topic: Topic) -> Result<Box<dyn Inbound<P>>> {
    Ok(match topic {
        Topic::Stereo | Topic::SimStereo => Box::new(ipc.publisher_as::<StereoFrame>(topic)?),
        Topic::RobotState | Topic::SimRobotState => {
            Box::new(ipc.publisher_as::<RobotState>(topic)?)
        }
        Topic::Keypoints => Box::new(ipc.publisher_as::<KeypointFrame>(topic)?),
        Topic::Action => Box::new(ipc.publisher_as::<ActionFrame>(topic)?),
        Topic::Target | Topic::SimCommand => Box::new(ipc.publisher_as::<TargetCommand>(topic)?),
        Topic::Verdict => Box::new(ipc.publisher_as::<SafetyVerdict>(topic)?),
        Topic::Heartbeat => Box::new(ipc.publisher_as::<Heartbeat>(topic)?),
    })
}
