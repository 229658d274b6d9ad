//! Loopback (127.0.0.1, port 0) tests of the gRPC transport against the delivery contract.

use super::*;
use skild_core::transition::{synthetic_batch, BatchDims, TransitionBatch};
use skild_core::transport::{
    BatchId, SenderConfig, TransitionReceiver, TransitionSender, TrySendError,
};
use skild_proto::v1::transition_ingest_client::TransitionIngestClient;
use skild_proto::v1::ShipRequest;
use std::time::Duration;

const DIMS: BatchDims = BatchDims {
    num_factors: 3,
    num_vars: 7,
    num_tasks: 2,
};
const WAIT: Duration = Duration::from_secs(10);

fn config(window: usize) -> SenderConfig {
    SenderConfig {
        window,
        ack_timeout: Duration::from_secs(30),
        epoch: 5,
    }
}

fn serve() -> (GrpcIngest, String) {
    let server = GrpcIngest::bind(([127, 0, 0, 1], 0).into(), IngestConfig::default()).unwrap();
    let url = format!("http://{}", server.local_addr());
    (server, url)
}

fn batch(k: u32) -> TransitionBatch {
    synthetic_batch(0, DIMS, 10, k)
}

fn recv(rx: &mut impl TransitionReceiver) -> TransitionBatch {
    rx.recv_timeout(WAIT)
        .unwrap()
        .expect("a batch within the wait")
}

#[test]
fn batches_arrive_in_order_with_content_and_acks_flow_back() {
    let (mut server, url) = serve();
    let mut tx = GrpcSender::connect(&url, 3, config(4)).unwrap();
    let sent: Vec<TransitionBatch> = (0..20).map(batch).collect();
    let producer = std::thread::spawn(move || {
        for b in sent {
            tx.send(b).unwrap();
        }
        tx.flush(WAIT).unwrap();
        tx.in_flight()
    });
    for k in 0..20u32 {
        let b = recv(&mut server);
        let mut want = batch(k);
        *want.header_mut() = *b.header();
        assert_eq!(b, want, "batch {k} arrives intact");
        assert_eq!((b.header().actor_id, b.header().seq), (3, k as u64 + 1));
        server.ack(BatchId::of(b.header())).unwrap();
    }
    assert_eq!(producer.join().unwrap(), 0, "every batch acknowledged");
    let c = server.counters()[&3];
    assert_eq!((c.batches, c.transitions, c.duplicates), (20, 200, 0));
}

#[test]
fn full_window_returns_full_without_growing() {
    let (mut server, url) = serve();
    let mut tx = GrpcSender::connect(&url, 1, config(3)).unwrap();
    for k in 0..3 {
        tx.try_send(batch(k)).unwrap();
    }
    for _ in 0..5 {
        assert!(matches!(
            tx.try_send(batch(9)),
            Err(TrySendError::Full { in_flight: 3, .. })
        ));
    }
    let last = (0..3).map(|_| recv(&mut server)).last().unwrap();
    assert!(
        server.try_recv().unwrap().is_none(),
        "refused batches never left the actor"
    );
    server.ack(BatchId::of(last.header())).unwrap();
    tx.flush(WAIT).unwrap();
    assert_eq!(tx.try_send(batch(3)).unwrap(), 4);
}

#[test]
fn restarted_learner_gets_exactly_the_unacknowledged_batches() {
    let (mut server, url) = serve();
    let addr = server.local_addr();
    let mut tx = GrpcSender::connect(&url, 2, config(8)).unwrap();
    for k in 0..5 {
        tx.try_send(batch(k)).unwrap();
    }
    let _one = recv(&mut server);
    let two = recv(&mut server);
    server.ack(BatchId::of(two.header())).unwrap();
    while tx.poll_acks().unwrap() < 2 {
        std::thread::sleep(Duration::from_millis(5));
    }
    server.shutdown(); // 3, 4, 5 were queued there and are gone with it
    let mut server = GrpcIngest::bind(addr, IngestConfig::default()).unwrap();
    assert_eq!(tx.reconnect().unwrap(), 3);
    let seqs: Vec<u64> = (0..3).map(|_| recv(&mut server).header().seq).collect();
    assert_eq!(seqs, [3, 4, 5]);
    assert!(server
        .recv_timeout(Duration::from_millis(100))
        .unwrap()
        .is_none());
    server
        .ack(BatchId {
            actor_id: 2,
            sender_epoch: 5,
            seq: 5,
        })
        .unwrap();
    tx.flush(WAIT).unwrap();
    assert_eq!(tx.resent(), 3);
}

#[test]
fn reconnect_to_the_same_learner_drops_resent_duplicates() {
    let (mut server, url) = serve();
    let mut tx = GrpcSender::connect(&url, 4, config(8)).unwrap();
    for k in 0..4 {
        tx.try_send(batch(k)).unwrap();
    }
    let first = recv(&mut server);
    server.ack(BatchId::of(first.header())).unwrap();
    // Wait until batches 2..4 are queued at the learner, then force a new stream.
    while server.counters().get(&4).map_or(0, |c| c.batches) < 4 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let resent = tx.reconnect().unwrap();
    assert_eq!(resent, 3, "seqs 2..=4 are unacknowledged");
    let seqs: Vec<u64> = (0..3).map(|_| recv(&mut server).header().seq).collect();
    assert_eq!(seqs, [2, 3, 4], "each once");
    assert!(server
        .recv_timeout(Duration::from_millis(200))
        .unwrap()
        .is_none());
    let dups = server.counters()[&4].duplicates;
    assert_eq!(
        dups, resent as u64,
        "every resend was a duplicate and dropped"
    );
}

#[test]
fn bad_version_and_malformed_batches_are_rejected_with_named_fields() {
    let (server, url) = serve();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let status = |req: ShipRequest| {
        rt.block_on(async {
            let mut client = TransitionIngestClient::connect(url.clone()).await.unwrap();
            let mut replies = client
                .ship(tokio_stream::iter(vec![req]))
                .await
                .unwrap()
                .into_inner();
            loop {
                match replies.message().await {
                    Ok(Some(_)) => continue,
                    Ok(None) => panic!("stream ended without an error"),
                    Err(s) => return s,
                }
            }
        })
    };
    let hello = ShipRequest {
        protocol_version: 9,
        actor_id: 1,
        sender_epoch: 1,
        batch: None,
    };
    let s = status(hello);
    assert_eq!(s.code(), tonic::Code::FailedPrecondition);
    assert!(
        s.message().contains("ShipRequest.protocol_version = 9"),
        "{}",
        s.message()
    );

    let mut b = batch(0);
    b.header_mut().seq = 1;
    b.header_mut().actor_id = 1;
    b.header_mut().sender_epoch = 1;
    let mut msg = crate::wire::batch_to_proto(b);
    msg.rewards = msg.rewards.slice(..3);
    let s = status(ShipRequest {
        protocol_version: 1,
        actor_id: 1,
        sender_epoch: 1,
        batch: Some(msg),
    });
    assert_eq!(s.code(), tonic::Code::InvalidArgument);
    assert!(s.message().contains("column `rewards`"), "{}", s.message());
    drop(server);
}
