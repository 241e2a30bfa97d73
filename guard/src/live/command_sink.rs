//! The pre-compensator's [`CommandSink`] over IPC: publishes each command on the plant's command
//! service.
//!
//! The service is created with `max_publishers(1)`, so while the guard holds this sink no other
//! process can command the plant; and if another process got there first, [`IpcCommandSink::open`]
//! fails with `CommandPublisherTaken` and the guard refuses to start.
//!
//! The publisher port lives in the port registry of the thread that opened it ([`super::ports`]):
//! open the sink on the pre-compensator's own thread (`precompensator::spawn_with` does).

use ipc_schema::transport::TransportError;
use ipc_schema::{ActuatorCommand, Domain};

use super::ports;
use crate::precompensator::{CommandSink, SinkError};

/// See the module docs.
#[derive(Debug)]
pub struct IpcCommandSink {
    key: u64,
}

impl IpcCommandSink {
    /// Takes the command service's only publisher, on the calling thread.
    pub fn open(domain: &Domain) -> Result<Self, TransportError> {
        let key = ports::next_key();
        ports::open_command_publisher(key, domain)?;
        Ok(Self { key })
    }
}

impl Drop for IpcCommandSink {
    fn drop(&mut self) {
        ports::close_command_publisher(self.key);
    }
}

impl CommandSink for IpcCommandSink {
    fn send(&mut self, cmd: &ActuatorCommand) -> Result<(), SinkError> {
        match ports::with_command_publisher(self.key, |p| p.publish(cmd)) {
            Some(Ok(_delivered)) => Ok(()),
            Some(Err(e)) => Err(SinkError(e.to_string())),
            // Reopening here could race another publisher for the only slot: refuse instead.
            None => Err(SinkError(
                "the command publisher belongs to another thread".into(),
            )),
        }
    }
}
