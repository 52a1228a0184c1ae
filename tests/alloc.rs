//! The daemon's per-frame path allocates nothing: a counting global
//! allocator watches `Ecu::on_frame` and `Ecu::on_timer` over every corner
//! state (startup, ok, bad CRC, wrong sequence, timeout into fail-safe,
//! recovery), after the core is built. Allocation on that path would mean
//! unbounded latency tails from the allocator and, on a gateway, memory that
//! can run out mid-drive.

use damper_ecu::core::ecu::Ecu;
use damper_ecu::files::config::LoadedConfig;
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn per_frame_and_timer_paths_do_not_allocate() {
    let config = LoadedConfig::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("config/damper-ecu-per-corner.toml"),
    )
    .unwrap();
    let settings = config.settings.clone();
    let corners: Vec<_> = settings.corners.iter().map(|c| c.lvdt).collect();
    // Frames made before counting starts: valid ones, one with a bad CRC.
    let frames: Vec<Vec<damper_ecu::core::contract::Frame>> = corners
        .iter()
        .map(|l| {
            (0..16u8)
                .map(|k| l.encode(-0.01 + k as f64 * 1e-4, 0.2, k))
                .collect()
        })
        .collect();
    let mut bad_crc = frames[0][3];
    bad_crc[7] ^= 0xFF;
    let mut ecu = Ecu::new(settings, Duration::ZERO);
    let mut sent = 0usize;

    // The counter itself works: one deliberate allocation is seen.
    COUNTING.store(true, Ordering::SeqCst);
    let probe = std::hint::black_box(Box::new(7u64));
    COUNTING.store(false, Ordering::SeqCst);
    drop(probe);
    assert_eq!(
        ALLOCATIONS.swap(0, Ordering::SeqCst),
        1,
        "the counting allocator counts"
    );

    COUNTING.store(true, Ordering::SeqCst);
    let mut t = Duration::ZERO;
    for round in 0..20_000u32 {
        t += Duration::from_millis(1);
        // Corner FL goes silent for 50 ms every 5 s: timeout, fail-safe,
        // recovery.
        let silent = round % 5000 > 4950;
        for (c, layout) in corners.iter().enumerate() {
            if c == 0 && silent {
                continue;
            }
            let k = (round as usize + if round % 997 == 0 { 5 } else { 0 }) & 15;
            let data = if c == 0 && round % 1013 == 0 {
                &bad_crc
            } else {
                &frames[c][k]
            };
            sent += ecu.on_frame(t, layout.id, data).len();
        }
        if ecu.next_deadline() <= t {
            sent += ecu.on_timer(t).len();
        }
        ecu.record_latency(40 + (round % 300) as u64);
    }
    sent += ecu.fail_safe_all().len();
    COUNTING.store(false, Ordering::SeqCst);

    let allocations = ALLOCATIONS.load(Ordering::SeqCst);
    let stats: Vec<_> = ecu.corner_stats().collect();
    assert!(sent > 80_000, "{sent}");
    let fl = stats[0].2;
    assert!(
        fl.timeouts >= 3 && fl.wrong_crc >= 10 && fl.fail_safe_sent > 0,
        "{fl:?}"
    );
    assert_eq!(
        allocations, 0,
        "{allocations} allocations on the per-frame path"
    );
}
