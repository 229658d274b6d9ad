//! Tests of the transition batch layout.

use super::*;
// Cleaning Car shapes (spec §4B): N = 6, V = 18, A = 7.
use skild_envs::mini_behavior::cleaning_car::SPEC as CAR;

fn record<'a>(obs: &'a [u8], next: &'a [u8], k: u32) -> TransitionRecord<'a> {
    let mut graph = Graph::identity(6);
    graph.set(5, 6);
    graph.set(5, 0);
    TransitionRecord {
        env: 3,
        obs,
        next_obs: next,
        action: 6,
        skill: Skill {
            factor: 5,
            parents: 0b110_0001,
            z: 3,
        },
        counter_before: 0,
        counter_after: 1,
        graph,
        true_graph: Graph::identity(6),
        rewards: [-1.0, 0.5, 2.0, 0.0, 0.0],
        task_success: 0b101,
        flags: TransitionFlags {
            terminated: false,
            truncated: k % 2 == 1,
            skill_done: true,
            option_resample: k == 0,
        },
        episode: 41,
        step: k,
    }
}

#[test]
fn bytes_per_transition_matches_the_formula() {
    // 2V + 8N + 4T + 22 = 36 + 48 + 12 + 22.
    assert_eq!(bytes_per_transition(&CAR), 118);
    let dims = BatchDims::of(&CAR);
    assert_eq!(
        dims,
        BatchDims {
            num_factors: 6,
            num_vars: 18,
            num_tasks: 3
        }
    );
}

#[test]
fn push_then_view_returns_every_field() {
    let obs: Vec<u8> = (0..18).map(|v| v % 4).collect();
    let next: Vec<u8> = (0..18).map(|v| (v + 1) % 2).collect();
    let mut batch = TransitionBatch::new(7, BatchDims::of(&CAR));
    for k in 0..5 {
        batch.push(&record(&obs, &next, k)).unwrap();
    }
    assert_eq!(batch.len(), 5);
    assert_eq!(batch.byte_size(), 5 * 118);
    for (k, view) in batch.iter().enumerate() {
        assert_eq!(view.record(), record(&obs, &next, k as u32));
    }
    assert!(batch.get(5).is_none());
    assert!(batch.get(2).unwrap().graph().get(5, 6));
    batch.check_spec(&CAR).unwrap();
}

#[test]
fn push_rejects_wrong_lengths_and_leaves_the_batch_unchanged() {
    let obs = [0u8; 17];
    let mut batch = TransitionBatch::new(1, BatchDims::of(&CAR));
    let err = batch.push(&record(&obs, &obs, 0)).unwrap_err();
    assert_eq!(
        err,
        BatchError::PushLength {
            field: "obs",
            got: 17,
            expected: 18
        }
    );
    assert!(batch.is_empty() && batch.byte_size() == 0);
}

#[test]
fn concatenated_layout_round_trips() {
    let batch = synthetic_batch(2, BatchDims::of(&CAR), 33, 9);
    let mut buf = vec![MaybeUninit::new(0xAAu8); batch.byte_size()];
    batch.write_concatenated(&mut buf).unwrap();
    let bytes: Vec<u8> = buf.iter().map(|b| unsafe { b.assume_init() }).collect();
    let back = BatchView::from_concatenated(*batch.header(), 33, &bytes).unwrap();
    assert_eq!(back.to_owned(), batch);
    let short = BatchView::from_concatenated(*batch.header(), 34, &bytes).unwrap_err();
    assert!(
        matches!(short, BatchError::PayloadLength { len: 34, .. }),
        "{short}"
    );
}

#[test]
fn a_view_reads_the_concatenated_layout_in_place_and_checks_it() {
    let batch = synthetic_batch(2, BatchDims::of(&CAR), 33, 9);
    let mut buf = vec![MaybeUninit::new(0u8); batch.byte_size()];
    batch.write_concatenated(&mut buf).unwrap();
    let mut bytes: Vec<u8> = buf.iter().map(|b| unsafe { b.assume_init() }).collect();
    let view = BatchView::from_concatenated(*batch.header(), 33, &bytes).unwrap();
    assert_eq!(view, batch.as_view());
    assert_eq!(view.to_owned(), batch);
    assert_eq!(view.col(Column::Env).as_ptr(), bytes.as_ptr(), "no copy");
    let records: Vec<_> = view.iter().map(|t| t.record()).collect();
    let want: Vec<_> = batch.iter().map(|t| t.record()).collect();
    assert_eq!(records, want);
    // The skill-factor column starts after env, obs, next_obs and action.
    let dims = BatchDims::of(&CAR);
    let at = [Column::Env, Column::Obs, Column::NextObs, Column::Action]
        .iter()
        .map(|c| 33 * c.width(&dims))
        .sum::<usize>();
    bytes[at + 5] = 6;
    let err = BatchView::from_concatenated(*batch.header(), 33, &bytes).unwrap_err();
    assert!(
        matches!(
            err,
            BatchError::FactorOutOfRange {
                index: 5,
                value: 6,
                ..
            }
        ),
        "{err}"
    );
    assert!(
        BatchView::split_concatenated(*batch.header(), 33, &bytes).is_ok(),
        "splitting checks lengths only"
    );
}

#[test]
fn decoding_rejects_bad_columns_naming_the_field() {
    let batch = synthetic_batch(2, BatchDims::of(&CAR), 4, 1);
    let (header, len, cols) = batch.clone().into_parts();

    let mut short = cols.clone();
    short[Column::Action as usize].pop();
    let err = TransitionBatch::from_columns(header, len, short).unwrap_err();
    assert!(
        matches!(
            err,
            BatchError::ColumnLength {
                column: "action",
                got: 7,
                expected: 8,
                ..
            }
        ),
        "{err}"
    );

    let mut bad_factor = cols.clone();
    bad_factor[Column::SkillFactor as usize][2] = 6;
    let err = TransitionBatch::from_columns(header, len, bad_factor).unwrap_err();
    assert_eq!(
        err,
        BatchError::FactorOutOfRange {
            index: 2,
            value: 6,
            num_factors: 6
        }
    );

    let mut bad_row = cols.clone();
    bad_row[Column::Graph as usize][4 * 6 + 3] = 0x80; // transition 1, row 0, bit 31
    let err = TransitionBatch::from_columns(header, len, bad_row).unwrap_err();
    assert!(
        matches!(
            err,
            BatchError::RowBitsOutOfRange {
                column: "graph",
                index: 1,
                ..
            }
        ),
        "{err}"
    );

    let mut bad_flags = cols.clone();
    bad_flags[Column::Flags as usize][0] = 0x10;
    let err = TransitionBatch::from_columns(header, len, bad_flags).unwrap_err();
    assert_eq!(
        err,
        BatchError::UnknownBits {
            column: "flags",
            index: 0,
            value: 0x10
        }
    );

    let mut bad_dims = header;
    bad_dims.dims.num_factors = 0;
    let err = TransitionBatch::from_columns(bad_dims, len, cols).unwrap_err();
    assert!(
        matches!(
            err,
            BatchError::BadDims {
                field: "num_factors",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn check_spec_rejects_out_of_range_values() {
    let obs = [0u8; 18];
    let mut next = [0u8; 18];
    next[17] = 6; // rag's last variable has cardinality 6
    let mut batch = TransitionBatch::new(1, BatchDims::of(&CAR));
    batch.push(&record(&obs, &next, 0)).unwrap();
    let err = batch.check_spec(&CAR).unwrap_err();
    assert!(
        matches!(
            err,
            BatchError::OutOfSpec {
                field: "next_obs",
                position: 17,
                value: 6,
                limit: 6,
                ..
            }
        ),
        "{err}"
    );

    let other = TransitionBatch::new(
        1,
        BatchDims {
            num_factors: 3,
            num_vars: 9,
            num_tasks: 1,
        },
    );
    assert!(matches!(
        other.check_spec(&CAR),
        Err(BatchError::DimsMismatch { .. })
    ));
}

#[test]
fn synthetic_batches_are_valid() {
    let batch = synthetic_batch(0, BatchDims::of(&CAR), 100, 5);
    let (h, n, cols) = batch.clone().into_parts();
    assert_eq!(TransitionBatch::from_columns(h, n, cols).unwrap(), batch);
    batch.check_spec(&CAR).unwrap();
}
