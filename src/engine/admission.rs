//! Admission: a worker lets the next scan into the dataflow only when its previous one is
//! written (room-level pipelines: the next room once the current one is done), so a run holds
//! about one scan per worker whatever the campaign's size.
use crate::engine::loader::{Handoff, Slot};
use crossbeam::channel::Receiver;
use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::rc::Rc;
use std::time::Duration;
use timely::dataflow::InputHandle;

/// The token input of a worker's dataflow.
pub(crate) type Tokens = InputHandle<u64, timely::container::CapacityContainerBuilder<Vec<u64>>>;

/// Feeds the scans of `rx` into `input` one at a time (room-level: a room at a time), the
/// decoded scan put in `stash` under its token, stepping the worker meanwhile; returns when
/// the loader is done. `finished` counts the scans whose outcome left the dataflow.
pub(crate) fn admit(
    worker: &mut timely::worker::Worker,
    input: &mut Tokens,
    rx: &Receiver<Handoff>,
    stash: &Rc<RefCell<HashMap<u64, Slot>>>,
    finished: &Rc<Cell<usize>>,
    room_level: bool,
) {
    // Admission: one scan (room-level: one room) in the dataflow at a time per worker.
    let mut admitted = 0usize;
    let mut current_room: Option<String> = None;
    let mut pending: Option<Handoff> = None;
    let mut open = true;
    while open {
        if pending.is_none() {
            match rx.try_recv() {
                Ok(item) => pending = Some(item),
                Err(crossbeam::channel::TryRecvError::Empty) => {}
                Err(crossbeam::channel::TryRecvError::Disconnected) => open = false,
            }
        }
        let idle = finished.get() == admitted;
        if let Some((seq, loaded)) = pending.take() {
            let same_room = room_level && current_room.as_deref() == Some(loaded.room.as_str());
            if idle || same_room {
                current_room = Some(loaded.room.clone());
                // Units come in room order, so each worker's epochs only grow.
                if loaded.epoch > *input.time() {
                    input.advance_to(loaded.epoch);
                }
                stash.borrow_mut().insert(seq, loaded.slot);
                input.send_batch(&mut vec![seq]);
                admitted += 1;
                worker.step();
                continue;
            }
            pending = Some((seq, loaded));
        }
        worker.step_or_park(Some(Duration::from_millis(2)));
    }
}
