//! `SampleOnDemand`'s batches: one drawn per credit, on the task that sends the response.
//!
//! A credit's batch is drawn where the credit is read, in the response body's own poll: the
//! connection hands the credit's frame to that task, which takes the credit, draws the
//! batch from the table (a few tree lookups under its lock; the items' buffers are shared,
//! not copied) and gives its frames to HTTP/2, with no other thread woken between. Before
//! round 42 a task read the credits and woke a blocking thread that drew the batch and sent
//! it through a channel to the response: three wake-ups per batch, which a learner one batch
//! ahead waits for every step (README, The replay server). A draw that has to wait for the
//! rate limiter (too few items, or samples ahead of inserts) goes to a blocking thread, as
//! every draw did before, so that the wait never holds up the runtime.

use std::pin::Pin;
use std::task::{Context, Poll, ready};

use fa_ddqn_proto::replay::v1 as pb;
use tokio::sync::OwnedSemaphorePermit;
use tokio_stream::Stream;
use tonic::codegen::BoxFuture;
use tonic::{Status, Streaming};
use tracing::debug;

use crate::service::{
    BatchWire, Sampler, blocking, credits_of, oversize_as_resource_exhausted, within,
};

/// The limit that bounds a sample stream's batches ahead of its client.
const LIMIT_KEY: &str = "limits.max_sample_in_flight";

/// The batches of one `SampleOnDemand` call: a batch per credit, in the wire form `B`, the
/// status once the client's requests end and their credits are used, or the first error
/// (a refused credit, a broken request stream, a failed draw) in place of the next batch.
pub(crate) struct OnDemand<B> {
    inbound: Streaming<pb::SampleCreditRequest>,
    sampler: Sampler,
    /// Credits granted and not yet drawn, at most `limit`.
    credits: u32,
    limit: u32,
    /// No more credits can come: the client closed its side.
    closed: bool,
    /// A draw waiting for the rate limiter on a blocking thread.
    waiting: Option<BoxFuture<B, Status>>,
    /// An error ended the stream.
    ended: bool,
    /// One of `limits.max_sample_streams`, held as long as the call.
    _permit: OwnedSemaphorePermit,
}

impl<B: BatchWire> OnDemand<B> {
    /// The stream after its first request: `first_credits` granted (checked against `limit`,
    /// `limits.max_sample_in_flight`), the rest read from `inbound`.
    pub(crate) fn new(
        inbound: Streaming<pb::SampleCreditRequest>,
        sampler: Sampler,
        first_credits: u32,
        limit: u32,
        permit: OwnedSemaphorePermit,
    ) -> Result<Self, Status> {
        let mut stream = Self {
            inbound,
            sampler,
            credits: 0,
            limit,
            closed: false,
            waiting: None,
            ended: false,
            _permit: permit,
        };
        stream.grant(first_credits)?;
        Ok(stream)
    }

    /// Adds `n` credits, refused when the outstanding ones would pass the limit.
    fn grant(&mut self, n: u32) -> Result<(), Status> {
        let total = u64::from(self.credits) + u64::from(n);
        within(
            "credits (granted and not yet used)",
            total,
            u64::from(self.limit),
            LIMIT_KEY,
        )?;
        self.credits = total as u32;
        Ok(())
    }

    /// Ends the stream with `status` in place of the next batch.
    fn fail(&mut self, status: Status) -> Poll<Option<Result<B, Status>>> {
        self.ended = true;
        Poll::Ready(Some(Err(status)))
    }

    /// Takes every credit that has arrived; an error when one is refused or the requests
    /// broke off.
    fn read_credits(&mut self, cx: &mut Context<'_>) -> Result<(), Status> {
        while !self.closed {
            match Pin::new(&mut self.inbound).poll_next(cx) {
                Poll::Ready(Some(Ok(request))) => {
                    credits_of(&request, false)
                        .and_then(|n| self.grant(n))
                        .inspect_err(|status| debug!(%status, "sample credits refused"))?;
                }
                Poll::Ready(Some(Err(status))) => {
                    debug!(%status, "sample credit stream failed");
                    return Err(oversize_as_resource_exhausted("SampleOnDemand", status));
                }
                Poll::Ready(None) => self.closed = true,
                Poll::Pending => break,
            }
        }
        Ok(())
    }
}

impl<B: BatchWire> Stream for OnDemand<B> {
    type Item = Result<B, Status>;

    fn poll_next(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        let this = self.get_mut();
        if this.ended {
            return Poll::Ready(None);
        }
        if let Err(status) = this.read_credits(cx) {
            return this.fail(status);
        }
        let waiting = match this.waiting.take() {
            Some(waiting) => waiting,
            None => {
                if this.credits == 0 {
                    return if this.closed {
                        Poll::Ready(None)
                    } else {
                        Poll::Pending
                    };
                }
                this.credits -= 1;
                match this.sampler.try_batch::<B>() {
                    Ok(Some(batch)) => return Poll::Ready(Some(Ok(batch))),
                    Ok(None) => {}
                    Err(error) => return this.fail(Status::from(error)),
                }
                let sampler = this.sampler.clone();
                Box::pin(blocking(move || sampler.batch::<B>()))
            }
        };
        let drawn = ready!(this.waiting.insert(waiting).as_mut().poll(cx));
        this.waiting = None;
        match drawn {
            Ok(batch) => Poll::Ready(Some(Ok(batch))),
            Err(status) => {
                debug!(%status, "sample stream ended");
                this.fail(status)
            }
        }
    }
}
