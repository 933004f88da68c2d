//! Freeing large structures off the critical path.
//!
//! At the end of a run over 10^5 jobs, freeing the job graph, the run memo and the reports
//! took ~0.15 s of a ~1 s no-op: one allocation at a time, on the thread the user waits
//! for. [`in_background`] hands such a value to a thread of its own; a process that exits
//! first leaves the freeing to the OS. A process that exits right after its one command
//! (the CLI) calls [`leave_to_exit`] first, and then nothing is freed at all: freed on
//! another thread, each block still went back through the allocator of the thread that made
//! it (mimalloc collects such frees on the owner's next allocations), ~40 ms of the main
//! thread's time and 0.2 s of the other core's at the end of a 10^5-job add-one.

use std::sync::atomic::{AtomicBool, Ordering};

static LEAVE_TO_EXIT: AtomicBool = AtomicBool::new(false);

/// From now on, values handed to [`in_background`] are left for the process's exit to
/// reclaim. Only for a process that exits once its work is done.
pub fn leave_to_exit() {
    LEAVE_TO_EXIT.store(true, Ordering::Relaxed);
}

/// Drops `value` on a new thread (here, when no thread can be started: `spawn` then drops
/// the closure, and the value with it), or not at all after [`leave_to_exit`]. Only for
/// values that own nothing but memory (and mappings): no file, lock or child to release.
pub fn in_background<T: Send + 'static>(value: T) {
    if LEAVE_TO_EXIT.load(Ordering::Relaxed) {
        std::mem::forget(value);
        return;
    }
    let _ = std::thread::Builder::new().name("hangar-drop".into()).spawn(move || drop(value));
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_value_is_dropped() {
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        struct Signal(std::sync::mpsc::Sender<()>);
        impl Drop for Signal {
            fn drop(&mut self) {
                let _ = self.0.send(());
            }
        }
        super::in_background(Signal(tx));
        rx.recv_timeout(std::time::Duration::from_secs(10)).expect("dropped on its thread");
    }
}
