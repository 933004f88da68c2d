//! Freeing large structures off the critical path.
//!
//! At the end of a run over 10^5 jobs, freeing the job graph, the run memo and the reports
//! took ~0.15 s of a ~1 s no-op: one allocation at a time, on the thread the user waits
//! for. [`in_background`] hands such a value to a thread of its own; a process that exits
//! first leaves the freeing to the OS.

/// Drops `value` on a new thread (here, when no thread can be started: `spawn` then drops
/// the closure, and the value with it).
pub fn in_background<T: Send + 'static>(value: T) {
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
