//! What MAVLink 2 signing adds to a tick: encoding one vehicle's tick datagram (its
//! SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET, as the control loop sends them)
//! unsigned and signed (a SHA-256 over each frame with the key), and verifying one received
//! ODOMETRY, the largest frame of a tick (a SHA-256 over its 233-byte payload). The difference
//! between the first two is signing's cost per vehicle-tick on the send path; the third is
//! its cost per sample on the receive path. Run: `cargo bench --bench signing`.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use formation::keyfile::SigningKey;
use formation::link::codec::{attitude_target, encode_into, encode_signed_into, position_target, Identity};
use formation::link::signing::{LinkSigning, Signer, Verifier};
use mavlink::dialects::common::{MavEstimatorType, MavFrame, MavMessage, ODOMETRY_DATA};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader};
use nalgebra::{Quaternion, Vector3};

const COMPANION: Identity = Identity { system_id: 245, component_id: 191 };
/// About mid-2024 in signing time (10 µs units since 2015).
const NOW: u64 = 300_000_000_000;

fn setpoints() -> [MavMessage; 2] {
    [
        position_target(1, 1234, &Vector3::new(1.0, 2.0, 3.0)),
        attitude_target(1, 1234, &Quaternion::new(0.9, 0.1, 0.2, 0.3)),
    ]
}

fn tick_datagram(c: &mut Criterion) {
    let messages = setpoints();
    let mut scratch = Vec::with_capacity(256);
    let mut group = c.benchmark_group("one vehicle's tick datagram");
    group.bench_function("unsigned", |b| {
        b.iter(|| {
            scratch.clear();
            for (k, message) in messages.iter().enumerate() {
                encode_into(&mut scratch, COMPANION, k as u8, black_box(message));
            }
            black_box(scratch.len())
        })
    });
    let mut signer = Signer::new(SigningKey::from_bytes([7; 32]), 1);
    let mut now = NOW;
    group.bench_function("signed", |b| {
        b.iter(|| {
            scratch.clear();
            now += 100;
            for (k, message) in messages.iter().enumerate() {
                encode_signed_into(&mut scratch, COMPANION, k as u8, black_box(message), &mut signer, now);
            }
            black_box(scratch.len())
        })
    });
    group.finish();
}

fn verify_odometry(c: &mut Criterion) {
    let key = SigningKey::from_bytes([7; 32]);
    let odometry = MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: 1,
        x: 1.5,
        q: [1.0, 0.0, 0.0, 0.0],
        pose_covariance: [f32::NAN; 21],
        velocity_covariance: [f32::NAN; 21],
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_AUTOPILOT,
        quality: 100,
        ..Default::default()
    });
    // A stream of frames with increasing timestamps, so each one verifies as fresh.
    let mut sender = Signer::new(key.clone(), 0);
    let frames: Vec<MAVLinkMessageRaw> = (0..4096u64)
        .map(|k| {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message_for_signing(
                MavHeader { system_id: 1, component_id: 1, sequence: k as u8 },
                &odometry,
            );
            sender.sign(&mut raw, NOW + k);
            MAVLinkMessageRaw::V2(raw)
        })
        .collect();
    let mut verifier = Verifier::new(LinkSigning { key, require: true });
    let mut next = 0;
    c.bench_function("verify one signed ODOMETRY", |b| {
        b.iter(|| {
            if next == frames.len() {
                verifier = Verifier::new(LinkSigning { key: SigningKey::from_bytes([7; 32]), require: true });
                next = 0;
            }
            let verdict = verifier.check(black_box(&frames[next]), NOW);
            next += 1;
            black_box(verdict)
        })
    });
}

criterion_group!(benches, tick_datagram, verify_odometry);
criterion_main!(benches);
