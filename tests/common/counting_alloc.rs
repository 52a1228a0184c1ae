//! A global allocator that counts the allocations made while it is told to,
//! for the tests that hold a path to zero allocations (`tests/alloc.rs`,
//! `tests/secoc_alloc.rs`). A test binary installs it with
//!
//! ```ignore
//! #[path = "common/counting_alloc.rs"]
//! mod counting_alloc;
//! #[global_allocator]
//! static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;
//! ```
//!
//! Counts are per thread: the allocations of the thread that runs `work`,
//! so tests of one binary that run in parallel do not count each other's.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting `alloc` and `realloc` while counting is
/// on for the allocating thread.
pub struct Counting;

thread_local! {
    // Const-initialised: reading them allocates nothing.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // During a thread's teardown the slots may be gone: not counted then.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        System.realloc(ptr, layout, new_size)
    }
}

/// What `work` returns and the allocations it made on this thread. The
/// counter is proved first: one deliberate allocation must be seen, so a
/// count of zero means zero, not an allocator that is not installed.
pub fn allocations_in<T>(work: impl FnOnce() -> T) -> (T, u64) {
    ALLOCATIONS.with(|n| n.set(0));
    COUNTING.with(|on| on.set(true));
    let probe = std::hint::black_box(Box::new(7u64));
    COUNTING.with(|on| on.set(false));
    drop(probe);
    assert_eq!(
        ALLOCATIONS.with(|n| n.replace(0)),
        1,
        "the counting allocator counts"
    );
    COUNTING.with(|on| on.set(true));
    let out = work();
    COUNTING.with(|on| on.set(false));
    (out, ALLOCATIONS.with(|n| n.replace(0)))
}
