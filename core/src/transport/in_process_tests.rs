//! Tests of the in-process transport against the delivery contract.

use super::*;
use crate::transition::{synthetic_batch, BatchDims};

const DIMS: BatchDims = BatchDims {
    num_factors: 3,
    num_vars: 7,
    num_tasks: 1,
};

fn config(window: usize) -> SenderConfig {
    SenderConfig {
        window,
        ack_timeout: Duration::from_secs(60),
        epoch: 11,
    }
}

fn batch(k: u32) -> TransitionBatch {
    synthetic_batch(0, DIMS, 4, k)
}

fn recv_seqs(rx: &mut InProcessReceiver) -> Vec<u64> {
    std::iter::from_fn(|| rx.try_recv().unwrap())
        .map(|b| b.header().seq)
        .collect()
}

#[test]
fn full_window_returns_full_and_holds_memory_bounded() {
    let (connect, mut rx) = in_process(64);
    let mut tx = connect.sender(5, config(3));
    for k in 0..3 {
        assert_eq!(tx.try_send(batch(k)).unwrap(), k as u64 + 1);
    }
    for _ in 0..10 {
        match tx.try_send(batch(9)) {
            Err(TrySendError::Full { batch, in_flight }) => {
                assert_eq!(in_flight, 3);
                assert_eq!(
                    batch.header().seq,
                    0,
                    "the refused batch comes back unstamped"
                );
            }
            other => panic!("expected Full, got {other:?}"),
        }
    }
    assert_eq!(tx.in_flight(), 3);
    assert_eq!(
        recv_seqs(&mut rx),
        vec![1, 2, 3],
        "refused batches never reached the link"
    );
}

#[test]
fn queue_capacity_also_pushes_back() {
    let (connect, _rx) = in_process(2);
    let mut tx = connect.sender(1, config(10));
    tx.try_send(batch(0)).unwrap();
    tx.try_send(batch(1)).unwrap();
    assert!(matches!(
        tx.try_send(batch(2)),
        Err(TrySendError::Full { in_flight: 2, .. })
    ));
}

#[test]
fn acks_release_the_send_buffer() {
    let (connect, mut rx) = in_process(64);
    let mut tx = connect.sender(5, config(3));
    for k in 0..3 {
        tx.try_send(batch(k)).unwrap();
    }
    let first = rx.try_recv().unwrap().unwrap();
    let second = rx.try_recv().unwrap().unwrap();
    assert_eq!(first.header().actor_id, 5);
    rx.ack(BatchId::of(second.header())).unwrap(); // cumulative: acks 1 and 2
    assert_eq!(tx.poll_acks().unwrap(), 2);
    assert_eq!(tx.in_flight(), 1);
    assert_eq!(tx.try_send(batch(3)).unwrap(), 4);
}

#[test]
fn reconnect_resends_exactly_the_unacknowledged_batches() {
    let (connect, mut rx) = in_process(64);
    let mut tx = connect.sender(2, config(8));
    let sent: Vec<TransitionBatch> = (0..5).map(batch).collect();
    for b in &sent {
        tx.try_send(b.clone()).unwrap();
    }
    let one = rx.try_recv().unwrap().unwrap();
    let two = rx.try_recv().unwrap().unwrap();
    rx.ack(BatchId::of(one.header())).unwrap();
    // Link drops with 3, 4, 5 still queued; 2 was delivered but not acknowledged.
    assert_eq!(tx.reconnect().unwrap(), 4, "seqs 2..=5 are unacknowledged");
    let rest: Vec<TransitionBatch> = std::iter::from_fn(|| rx.try_recv().unwrap()).collect();
    assert_eq!(
        rest.iter().map(|b| b.header().seq).collect::<Vec<_>>(),
        vec![3, 4, 5]
    );
    assert_eq!(rx.ledger().duplicates(), 1, "the resent seq 2 was dropped");
    // Every batch arrived exactly once, with its content intact.
    for (got, want) in [one, two].iter().chain(&rest).zip(&sent) {
        assert_eq!(
            got.col(crate::transition::Column::Step),
            want.col(crate::transition::Column::Step)
        );
        assert_eq!(got.len(), want.len());
    }
    rx.ack(BatchId::of(rest[2].header())).unwrap();
    tx.flush(Duration::from_secs(5)).unwrap();
    assert_eq!(tx.in_flight(), 0);
}

#[test]
fn restarted_actor_with_a_new_epoch_is_new_data() {
    let (connect, mut rx) = in_process(64);
    let mut old = connect.sender(4, config(4));
    old.try_send(batch(0)).unwrap();
    assert_eq!(recv_seqs(&mut rx), vec![1]);
    let mut new = connect.sender(
        4,
        SenderConfig {
            epoch: 12,
            ..config(4)
        },
    );
    new.try_send(batch(1)).unwrap();
    old.try_send(batch(2)).unwrap();
    assert_eq!(
        recv_seqs(&mut rx),
        vec![1, 2],
        "new epoch seq 1, then old epoch seq 2 (a new stream again)"
    );
}

#[test]
fn blocking_send_waits_for_acks_from_another_thread() {
    let (connect, mut rx) = in_process(4);
    let mut tx = connect.sender(9, config(2));
    let producer = std::thread::spawn(move || {
        for k in 0..50 {
            tx.send(batch(k)).unwrap();
        }
        tx.flush(Duration::from_secs(30)).unwrap();
        tx.in_flight()
    });
    let mut seqs = Vec::new();
    while seqs.len() < 50 {
        let b = rx.recv().unwrap();
        seqs.push(b.header().seq);
        rx.ack(BatchId::of(b.header())).unwrap();
    }
    assert_eq!(producer.join().unwrap(), 0);
    assert_eq!(seqs, (1..=50).collect::<Vec<u64>>());
    assert!(
        matches!(rx.recv(), Err(TransportError::Closed(_))),
        "sender gone"
    );
}

#[test]
fn dropped_receiver_closes_senders() {
    let (connect, rx) = in_process(4);
    let mut tx = connect.sender(1, config(2));
    drop(rx);
    assert!(matches!(
        tx.try_send(batch(0)),
        Err(TrySendError::Transport(TransportError::Closed(_)))
    ));
    assert!(matches!(tx.send(batch(0)), Err(TransportError::Closed(_))));
}

#[test]
fn try_recv_with_lends_the_sent_batch_without_copying_it() {
    use crate::transition::Column;
    let (connect, mut rx) = in_process(8);
    let mut tx = connect.sender(2, config(4));
    let sent = batch(3);
    let shipped = sent.clone();
    let obs_at = shipped.col(Column::Obs).as_ptr();
    tx.send(shipped).unwrap();
    let (id, at, got) = rx
        .try_recv_with(|b| {
            (
                BatchId::of(b.header()),
                b.col(Column::Obs).as_ptr(),
                b.to_owned(),
            )
        })
        .unwrap()
        .expect("the batch is waiting");
    assert_eq!(at, obs_at, "the receiver reads the sender's own buffer");
    let mut want = sent;
    *want.header_mut() = *got.header();
    assert_eq!(got, want);
    assert!(
        rx.try_recv_with(|_| ()).unwrap().is_none(),
        "delivered once"
    );
    rx.ack(id).unwrap();
    tx.flush(Duration::from_secs(5)).unwrap();
}
