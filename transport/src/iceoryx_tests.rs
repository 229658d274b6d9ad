//! Tests of the iceoryx2 transport on this host (each test its own run name).

use super::*;
use skild_core::transition::synthetic_batch;

const DIMS: BatchDims = BatchDims {
    num_factors: 6,
    num_vars: 18,
    num_tasks: 3,
};
const WAIT: Duration = Duration::from_secs(10);

fn shm(test: &str) -> ShmConfig {
    ShmConfig {
        payload_capacity: 64 << 10,
        max_window: 4,
        max_senders: 4,
        ..ShmConfig::new(&format!("test-{}-{test}", std::process::id()))
    }
}

fn config(window: usize) -> SenderConfig {
    SenderConfig {
        window,
        ack_timeout: Duration::from_secs(30),
        epoch: 21,
    }
}

fn batch(k: u32) -> TransitionBatch {
    synthetic_batch(0, DIMS, 50, k)
}

fn recv(rx: &mut ShmReceiver) -> TransitionBatch {
    rx.recv_timeout(WAIT)
        .unwrap()
        .expect("a batch within the wait")
}

#[test]
fn batches_arrive_in_order_and_acks_release_the_window() {
    let cfg = shm("order");
    let mut rx = ShmReceiver::bind(&cfg).unwrap();
    let mut tx = ShmSender::connect(&cfg, 7, config(4)).unwrap();
    let producer = std::thread::spawn(move || {
        for k in 0..40 {
            tx.send(batch(k)).unwrap();
        }
        tx.flush(WAIT).unwrap();
        tx.in_flight()
    });
    for k in 0..40u32 {
        let b = recv(&mut rx);
        let mut want = batch(k);
        *want.header_mut() = *b.header();
        assert_eq!(b, want, "batch {k} arrives intact");
        assert_eq!((b.header().actor_id, b.header().seq), (7, k as u64 + 1));
        rx.ack(BatchId::of(b.header())).unwrap();
    }
    assert_eq!(producer.join().unwrap(), 0);
    assert_eq!(rx.ledger().duplicates(), 0);
}

#[test]
fn full_window_returns_full_and_too_large_is_refused() {
    let cfg = shm("full");
    let mut rx = ShmReceiver::bind(&cfg).unwrap();
    let mut tx = ShmSender::connect(&cfg, 1, config(8)).unwrap(); // capped at max_window = 4
    for k in 0..4 {
        tx.try_send(batch(k)).unwrap();
    }
    assert!(matches!(
        tx.try_send(batch(4)),
        Err(TrySendError::Full { in_flight: 4, .. })
    ));
    let big = synthetic_batch(0, DIMS, 1000, 0); // 118 kB > 64 KiB
    assert!(matches!(
        tx.try_send(big),
        Err(TrySendError::Transport(TransportError::TooLarge { .. }))
    ));
    let seqs: Vec<u64> = (0..4).map(|_| recv(&mut rx).header().seq).collect();
    assert_eq!(seqs, [1, 2, 3, 4]);
    assert!(rx.try_recv().unwrap().is_none());
    rx.ack(BatchId {
        actor_id: 1,
        sender_epoch: 21,
        seq: 4,
    })
    .unwrap();
    tx.flush(WAIT).unwrap();
    assert_eq!(tx.try_send(batch(5)).unwrap(), 5);
}

#[test]
fn reconnected_sender_resends_exactly_the_unacknowledged_batches() {
    let cfg = shm("resend");
    let mut rx = ShmReceiver::bind(&cfg).unwrap();
    let mut tx = ShmSender::connect(&cfg, 2, config(4)).unwrap();
    for k in 0..4 {
        tx.try_send(batch(k)).unwrap();
    }
    let one = recv(&mut rx);
    let two = recv(&mut rx);
    rx.ack(BatchId::of(one.header())).unwrap();
    // The receiver keeps polling (it answers the hello) while the sender reconnects.
    let reconnecting = std::thread::spawn(move || {
        let n = tx.reconnect().unwrap();
        (n, tx)
    });
    // Collect every new batch until the reconnect is done and the link stays quiet.
    let mut seqs = vec![two.header().seq];
    loop {
        match rx.recv_timeout(Duration::from_millis(300)).unwrap() {
            Some(b) => seqs.push(b.header().seq),
            None if reconnecting.is_finished() => break,
            None => {}
        }
    }
    let (resent, mut tx) = reconnecting.join().unwrap();
    assert_eq!(resent, 3, "seqs 2..=4 were unacknowledged");
    assert_eq!(seqs, [2, 3, 4], "each batch delivered exactly once");
    assert!(
        rx.ledger().duplicates() >= 1,
        "the resent seq 2 was dropped"
    );
    rx.ack(BatchId {
        actor_id: 2,
        sender_epoch: 21,
        seq: 4,
    })
    .unwrap();
    tx.flush(WAIT).unwrap();
    assert_eq!(tx.in_flight(), 0);
}

#[test]
fn restarted_receiver_gets_the_unacknowledged_batches() {
    let cfg = shm("restart");
    let mut rx = ShmReceiver::bind(&cfg).unwrap();
    let mut tx = ShmSender::connect(&cfg, 3, config(4)).unwrap();
    for k in 0..3 {
        tx.try_send(batch(k)).unwrap();
    }
    let one = recv(&mut rx);
    rx.ack(BatchId::of(one.header())).unwrap();
    while tx.poll_acks().unwrap() < 1 {
        std::thread::yield_now();
    }
    drop(rx); // learner exits with 2 and 3 unread
    let mut rx = ShmReceiver::bind(&cfg).unwrap();
    let reconnecting = std::thread::spawn(move || tx.reconnect().unwrap());
    let mut seqs = Vec::new();
    loop {
        match rx.recv_timeout(Duration::from_millis(300)).unwrap() {
            Some(b) => seqs.push(b.header().seq),
            None if reconnecting.is_finished() => break,
            None => {}
        }
    }
    assert_eq!(reconnecting.join().unwrap(), 2);
    assert_eq!(seqs, [2, 3]);
}

#[test]
fn a_busy_sender_does_not_starve_the_others() {
    let cfg = shm("fair");
    let mut rx = ShmReceiver::bind(&cfg).unwrap();
    let mut senders: Vec<ShmSender> = (1..=3)
        .map(|id| ShmSender::connect(&cfg, id, config(4)).unwrap())
        .collect();
    // Every sender fills its window before the receiver reads anything.
    for tx in &mut senders {
        for k in 0..4 {
            tx.try_send(batch(k)).unwrap();
        }
    }
    std::thread::sleep(Duration::from_millis(100));
    let order: Vec<u32> = (0..12)
        .map(|_| {
            let b = recv(&mut rx);
            rx.ack(BatchId::of(b.header())).unwrap();
            b.header().actor_id
        })
        .collect();
    assert_eq!(order, [1, 2, 3].repeat(4), "served round-robin");
}

#[test]
fn batches_read_in_place_are_intact_and_their_samples_come_back() {
    // 3 senders × window 4 = 12 batches waiting, past the in-place budget of max_window = 4:
    // the first 4 are read from shared memory, the rest copied out. Three rounds: a sample
    // that was never released would leave its publisher without one to loan.
    let cfg = shm("in-place");
    let mut rx = ShmReceiver::bind(&cfg).unwrap();
    let mut senders: Vec<ShmSender> = (1..=3)
        .map(|id| ShmSender::connect(&cfg, id, config(4)).unwrap())
        .collect();
    for round in 0..3u32 {
        for tx in &mut senders {
            for k in 0..4 {
                tx.send(batch(round * 4 + k)).unwrap();
            }
        }
        std::thread::sleep(Duration::from_millis(50));
        for _ in 0..12 {
            let (id, got) = rx
                .recv_timeout_with(WAIT, |b| (BatchId::of(b.header()), b.to_owned()))
                .unwrap()
                .expect("a batch within the wait");
            let mut want = batch(round * 4 + (id.seq as u32 - 1) % 4);
            *want.header_mut() = *got.header();
            assert_eq!(got, want, "batch {id:?} arrives intact");
            rx.ack(id).unwrap();
        }
        assert_eq!(rx.in_place, 0, "every sample was released");
        for tx in &mut senders {
            tx.flush(WAIT).unwrap();
        }
    }
    assert!(rx.try_recv().unwrap().is_none());
}

#[test]
fn a_malformed_sample_is_refused_and_the_receiver_goes_on() {
    let cfg = shm("refuse");
    let mut rx = ShmReceiver::bind(&cfg).unwrap();
    let mut bad_tx = ShmSender::connect(&cfg, 1, config(4)).unwrap();
    let mut good_tx = ShmSender::connect(&cfg, 2, config(4)).unwrap();
    // The batch format cannot stop a sender from writing a factor index past N.
    let proto = batch(0);
    let mut record = proto.get(0).unwrap().record();
    record.skill.factor = 200;
    let mut bad = TransitionBatch::new(0, DIMS);
    bad.push(&record).unwrap();
    bad_tx.try_send(bad).unwrap();
    good_tx.try_send(batch(1)).unwrap();
    let got = recv(&mut rx);
    assert_eq!(
        got.header().actor_id,
        2,
        "the good actor's batch still arrives"
    );
    assert_eq!(rx.refused(), 1);
    rx.ack(BatchId::of(got.header())).unwrap();
    good_tx.flush(WAIT).unwrap();
    assert_eq!(
        bad_tx.poll_acks().unwrap(),
        0,
        "the refused batch is never acknowledged"
    );
    assert!(rx.try_recv().unwrap().is_none());
}
