//! The transport a team runs over: three topics of byte messages (control from the
//! world, actions to the world, increment blocks among robots), published by writing in
//! place and received by borrowing, so that a shared-memory transport copies nothing.
//! [`InProc`] is the in-process transport (threads and channels); the iceoryx2
//! transport lives in `iox2.rs`, the Zenoh transport (feature `zenoh`) in `zenoh.rs`.

use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, unbounded};
use thiserror::Error;

/// A team's message streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// World → robots: [`super::protocol::Message`] messages.
    Control,
    /// Robots → world: [`super::protocol::Message`] messages.
    Actions,
    /// Robots → robots (and the world, which counts them): [`crate::wire`] blocks.
    Blocks,
}

/// Why a transport operation failed.
#[derive(Debug, Error)]
pub enum TransportError {
    /// The peers are gone (channel closed).
    #[error("the team's transport is closed")]
    Closed,
    /// An iceoryx2 operation failed.
    #[error("transport error: {what}: {source}")]
    Iceoryx2 {
        /// What was being done.
        what: &'static str,
        /// The iceoryx2 error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A Zenoh operation failed (the `zenoh` transport).
    #[error("Zenoh transport: {what}: {reason}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Why (Zenoh's error, as text: it says everything in one message).
        reason: String,
    },
    /// A subscriber stopped reading: its buffer stayed full for the delivery timeout, and
    /// a strict endpoint's publish failed rather than overwrite or drop the message.
    #[error(
        "{subscriber} stopped reading {service}: its buffer stayed full for 2 s, so this publish failed \
         (a strict team drops nothing silently; stop or fix that reader, or run the team tolerant)"
    )]
    Stalled {
        /// The service whose subscriber stalled (`fedaif/<run>/<topic>`).
        service: String,
        /// Who: the subscriber's port name and its node (name and pid), as far as known.
        subscriber: String,
    },
    /// A party's block stream admits one publisher, and another process holds it.
    #[error(
        "{service} (the block stream of {party}) already has its one publisher, held by {holder}: \
         another process speaks for {party} (stop it, or give this team another run id)"
    )]
    PublisherTaken {
        /// The service.
        service: String,
        /// Whose stream it is.
        party: String,
        /// Who holds it (node name and pid), as far as known.
        holder: String,
    },
    /// This endpoint does not publish on the topic.
    #[error("this endpoint does not publish on {0:?}")]
    NotPublisher(Topic),
    /// An addressee is not on the team.
    #[error("no robot {robot} in a team of {team}")]
    NoSuchRobot {
        /// The addressee.
        robot: usize,
        /// The team size.
        team: usize,
    },
    /// The process was asked to stop (SIGINT or SIGTERM).
    #[error("interrupted by a signal")]
    Interrupted,
    /// The message could not be written (its encoder refused it); nothing was sent.
    #[error("encoding a message: {0}; nothing was sent")]
    Encode(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// Removing a dead node's resources failed.
    #[error("removing a dead node's resources: {0}")]
    Cleanup(#[source] iceoryx2::node::NodeCleanupFailure),
}

/// Writes a message in place (every byte); an error drops the message unsent.
pub type Fill<'a> = dyn FnMut(&mut [u8]) -> Result<(), TransportError> + 'a;

/// An endpoint a message is meant for, in a wake-up hint ([`Transport::publish_to`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Addressee {
    /// The world server.
    World,
    /// Robot `i`.
    Robot(usize),
}

/// Where a received message came from, as far as the transport can tell. iceoryx2 gives
/// every party a stream of its own that admits one publisher, and names the publisher of
/// every sample by an id no other process can take ([`Origin::World`], [`Origin::Robot`],
/// [`Origin::Observer`]); a receiver accepts a block only from the publisher the world
/// admitted for its stream. Zenoh keeps a key per sender and names the stream by it,
/// with one id for every stream (who may put on a key is the network configuration's to
/// say). The in-process transport tells no publishers apart ([`Origin::Unchecked`]: its
/// parties are one program).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Origin {
    /// The transport cannot tell publishers apart: the message is taken on its content.
    Unchecked,
    /// On the world's stream, from the publisher with this id.
    World(u128),
    /// On robot `.0`'s stream, from the publisher with this id.
    Robot(usize, u128),
    /// On observer `.0`'s stream (a tap, which may publish but is never admitted), or, over
    /// Zenoh, on a key of no party (`.0` is then `usize::MAX`).
    Observer(usize, u128),
}

/// One endpoint of a team's transport.
pub trait Transport {
    /// Publish a message of `len` bytes on `topic`; `fill` writes it in place (every
    /// byte), or fails, and then nothing is sent. The publishing endpoint does not
    /// receive its own message.
    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError>;

    /// [`Transport::publish`], with the endpoints the message is for. On
    /// [`Topic::Control`] (the world's messages to robots) `to` is the delivery list: only
    /// those robots receive it. On the other topics it is a hint: the message is
    /// delivered exactly as by `publish` (every endpoint subscribed to `topic` receives
    /// it), but a transport may wake only the endpoints in `to`; the others find it at
    /// their next wake-up or poll. Use it when no one outside `to` needs to react to the
    /// message promptly.
    fn publish_to(
        &mut self,
        topic: Topic,
        to: &[Addressee],
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        let _ = to;
        self.publish(topic, len, fill)
    }

    /// [`Transport::publish_to`] when `to` is given, [`Transport::publish`] when `None`.
    fn publish_for(
        &mut self,
        topic: Topic,
        to: Option<&[Addressee]>,
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        match to {
            Some(to) => self.publish_to(topic, to, len, fill),
            None => self.publish(topic, len, fill),
        }
    }

    /// Wait up to `timeout` for messages on the endpoint's topics and hand each to `on`
    /// (borrowed, valid only during the call) with where it came from. Returns the number
    /// delivered.
    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError>;

    /// [`Transport::poll_from`] for a receiver that does not look at origins.
    fn poll(&mut self, timeout: Duration, on: &mut dyn FnMut(Topic, &[u8])) -> Result<usize, TransportError> {
        self.poll_from(timeout, &mut |topic, _, bytes| on(topic, bytes))
    }

    /// The id of this endpoint's block publisher, which the world admits (from a robot's
    /// Hello) and announces to the team; `None` where the transport has no such ids.
    fn block_publisher(&self) -> Option<u128> {
        None
    }

    /// Re-establish the endpoint's links after its party lost touch with the team (a
    /// tolerant robot does this before it says Hello again). Over Zenoh it opens a new
    /// session, whose links and declarations are new: one that lived through a long
    /// outage may never be heard again. Nothing to do by default (shared memory).
    fn reconnect(&mut self) -> Result<(), TransportError> {
        Ok(())
    }

    /// What a fault injector wrapped around this endpoint did (none by default).
    fn fault_stats(&self) -> super::faults::FaultStats {
        super::faults::FaultStats::default()
    }
}

/// The in-process transport: every endpoint gets its own queue; a publish copies the
/// message to each other endpoint subscribed to its topic. Endpoint 0 is the world and
/// endpoint `i + 1` robot `i` (the addressees of [`Transport::publish_to`]).
#[derive(Debug)]
pub struct InProc {
    me: usize,
    rx: Receiver<Message>,
    peers: Vec<(Vec<Topic>, Sender<Message>)>,
}

/// A message in flight on the in-process transport.
type Message = (Topic, Vec<u8>);

impl InProc {
    /// Endpoints for a team; `subscriptions[k]` lists the topics endpoint k receives.
    pub fn team(subscriptions: &[Vec<Topic>]) -> Vec<InProc> {
        let chans: Vec<_> = subscriptions.iter().map(|_| unbounded()).collect();
        let peers: Vec<_> = subscriptions
            .iter()
            .zip(&chans)
            .map(|(s, (tx, _))| (s.clone(), tx.clone()))
            .collect();
        chans
            .into_iter()
            .enumerate()
            .map(|(me, (_, rx))| InProc {
                me,
                rx,
                peers: peers.clone(),
            })
            .collect()
    }
}

impl InProc {
    /// Copy the message to every other endpoint subscribed to `topic` (to those in
    /// `only` alone, when given: endpoint 0 is the world, endpoint `i + 1` robot `i`).
    fn deliver(
        &mut self,
        topic: Topic,
        only: Option<&[Addressee]>,
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        let mut buf = vec![0u8; len];
        fill(&mut buf)?;
        for (k, (topics, tx)) in self.peers.iter().enumerate() {
            let addressed = only.is_none_or(|to| {
                to.iter().any(|a| match a {
                    Addressee::World => k == 0,
                    Addressee::Robot(i) => k == i + 1,
                })
            });
            if k != self.me && topics.contains(&topic) && addressed {
                // A peer that has finished is not an error for the others.
                let _ = tx.send((topic, buf.clone()));
            }
        }
        Ok(())
    }
}

impl Transport for InProc {
    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError> {
        self.deliver(topic, None, len, fill)
    }

    fn publish_to(
        &mut self,
        topic: Topic,
        to: &[Addressee],
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        let only = (topic == Topic::Control).then_some(to);
        self.deliver(topic, only, len, fill)
    }

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError> {
        let deadline = Instant::now() + timeout;
        let first = match self.rx.recv_deadline(deadline) {
            Ok(m) => m,
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => return Ok(0),
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => return Err(TransportError::Closed),
        };
        on(first.0, Origin::Unchecked, &first.1);
        let mut n = 1;
        while let Ok((topic, msg)) = self.rx.try_recv() {
            on(topic, Origin::Unchecked, &msg);
            n += 1;
        }
        Ok(n)
    }
}
