//! Service names and per-domain isolation.
//!
//! Every service lives under `delayguard/<domain>/...`. A domain also gets its own iceoryx2
//! configuration (a file prefix for `/dev/shm` and a root directory), so two runs on one machine
//! — two tests running in parallel, say — never open each other's services or trip over each
//! other's stale resources.

use iceoryx2::prelude::{Config, FileName, Path, SemanticString};

/// The longest domain name accepted.
pub const MAX_DOMAIN_LEN: usize = 48;

/// Why a domain or service name was refused.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("domain {0:?} is invalid: use 1-{MAX_DOMAIN_LEN} characters from [A-Za-z0-9_-]")]
    InvalidDomain(String),
    #[error("policy name {0:?} is invalid: use 1-32 characters from [A-Za-z0-9_-]")]
    InvalidPolicyName(String),
    #[error("iceoryx2 rejected the name {0:?}")]
    Iceoryx(String),
}

fn is_name_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_' || c == '-'
}

/// A validated domain: the namespace of one run.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Domain(String);

impl Domain {
    pub fn new(name: &str) -> Result<Self, ServiceError> {
        if name.is_empty() || name.len() > MAX_DOMAIN_LEN || !name.chars().all(is_name_char) {
            return Err(ServiceError::InvalidDomain(name.to_owned()));
        }
        Ok(Self(name.to_owned()))
    }

    /// A domain nobody else is using: `<stem>-<pid>-<nanos>`, for tests.
    pub fn unique(stem: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        let stem: String = stem.chars().filter(|&c| is_name_char(c)).take(20).collect();
        let stem = if stem.is_empty() {
            "t".to_owned()
        } else {
            stem
        };
        Self(format!(
            "{stem}-{}-{:x}",
            std::process::id(),
            nanos & 0xffff_ffff_ffff
        ))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// A short, stable tag of the domain name (FNV-1a 64, low 48 bits, hex).
    ///
    /// iceoryx2 event listeners are Unix datagram sockets named
    /// `<root dir><prefix><39-digit listener id>.event`, and a socket path has at most 107
    /// bytes. A 48-character domain written out in both the directory and the prefix would not
    /// fit, so both carry this 12-character tag instead.
    pub fn tag(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in self.0.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        format!("{:012x}", h & 0xffff_ffff_ffff)
    }

    /// The file prefix every shared-memory object of this domain carries in `/dev/shm`:
    /// `dg<tag>_`.
    pub fn shm_prefix(&self) -> String {
        format!("dg{}_", self.tag())
    }

    /// The directory iceoryx2 keeps this domain's service and node files and event sockets
    /// in: `/tmp/dg-iox2/<tag>/`.
    pub fn root_dir(&self) -> std::path::PathBuf {
        std::path::PathBuf::from(format!("/tmp/dg-iox2/{}/", self.tag()))
    }

    /// An iceoryx2 configuration isolated to this domain.
    pub fn iceoryx_config(&self) -> Result<Config, ServiceError> {
        let mut config = Config::default();
        let prefix = self.shm_prefix();
        config.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(|_| ServiceError::Iceoryx(prefix.clone()))?;
        let root = self.root_dir();
        let root = root.to_string_lossy();
        let path =
            Path::new(root.as_bytes()).map_err(|_| ServiceError::Iceoryx(root.to_string()))?;
        config.global.set_root_path(&path);
        Ok(config)
    }

    /// Removes every shared-memory object and iceoryx2 file of this domain. Call it when a run
    /// is over (tests call it also when they fail); it is harmless when nothing is left.
    pub fn remove_resources(&self) -> std::io::Result<usize> {
        let prefix = self.shm_prefix();
        let mut removed = 0;
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for entry in entries.flatten() {
                if entry.file_name().to_string_lossy().starts_with(&prefix)
                    && std::fs::remove_file(entry.path()).is_ok()
                {
                    removed += 1;
                }
            }
        }
        let root = self.root_dir();
        if root.exists() {
            std::fs::remove_dir_all(&root)?;
            removed += 1;
        }
        Ok(removed)
    }

    pub fn services(&self) -> Services {
        Services {
            root: format!("delayguard/{}", self.0),
        }
    }
}

impl std::fmt::Display for Domain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The names of every service of one domain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Services {
    root: String,
}

impl Services {
    /// Publish-subscribe, `VehicleState`, published by the plant.
    pub fn plant_state(&self) -> String {
        format!("{}/plant/state", self.root)
    }

    /// Publish-subscribe, `ActuatorCommand`, created with `max_publishers(1)`: only one
    /// process (the guard) can command the plant.
    pub fn plant_command(&self) -> String {
        format!("{}/plant/command", self.root)
    }

    /// Request-response, `PolicyQuery` → `PolicyAction`, served by the policy `name`.
    pub fn policy(&self, name: &str) -> Result<String, ServiceError> {
        validate_policy_name(name)?;
        Ok(format!("{}/policy/{name}", self.root))
    }

    /// Publish-subscribe, `GuardTelemetry`, one sample per guard cycle.
    pub fn guard_telemetry(&self) -> String {
        format!("{}/guard/telemetry", self.root)
    }

    /// Request-response, `[u8]` → `[u8]` (bincode `ControlRequest` → `ControlReply`).
    pub fn guard_control(&self) -> String {
        format!("{}/guard/control", self.root)
    }
}

/// Policy names are used in service names and in fixed-size telemetry fields.
pub fn validate_policy_name(name: &str) -> Result<(), ServiceError> {
    if name.is_empty()
        || name.len() > crate::payload::POLICY_NAME_CAPACITY
        || !name.chars().all(is_name_char)
    {
        return Err(ServiceError::InvalidPolicyName(name.to_owned()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_live_under_the_domain() {
        let s = Domain::new("run-1").unwrap().services();
        assert_eq!(s.plant_state(), "delayguard/run-1/plant/state");
        assert_eq!(s.plant_command(), "delayguard/run-1/plant/command");
        assert_eq!(s.policy("mlp").unwrap(), "delayguard/run-1/policy/mlp");
        assert_eq!(s.guard_telemetry(), "delayguard/run-1/guard/telemetry");
        assert_eq!(s.guard_control(), "delayguard/run-1/guard/control");
    }

    #[test]
    fn bad_names_are_refused() {
        for bad in [
            "",
            "a/b",
            "has space",
            "ümlaut",
            &"x".repeat(MAX_DOMAIN_LEN + 1),
        ] {
            assert!(Domain::new(bad).is_err(), "{bad:?} accepted");
        }
        let s = Domain::new("d").unwrap().services();
        assert!(s.policy("../x").is_err());
        assert!(s.policy("").is_err());
        assert!(s.policy(&"p".repeat(33)).is_err());
    }

    #[test]
    fn unique_domains_differ_and_are_valid() {
        let a = Domain::unique("test/with bad chars");
        std::thread::sleep(std::time::Duration::from_millis(1));
        let b = Domain::unique("test/with bad chars");
        assert_ne!(a, b);
        assert!(Domain::new(a.as_str()).is_ok());
    }

    #[test]
    fn config_is_isolated_per_domain() {
        let d = Domain::new("iso").unwrap();
        let c = d.iceoryx_config().unwrap();
        assert_eq!(c.global.prefix.as_str(), format!("dg{}_", d.tag()));
        assert_ne!(c, Config::default());
        // FNV-1a 64 of "iso", low 48 bits: a fixed value, so other tools can compute it.
        assert_eq!(d.tag(), "06192bfa0f0e");
    }

    #[test]
    fn event_socket_paths_fit_for_the_longest_domain() {
        let d = Domain::new(&"x".repeat(MAX_DOMAIN_LEN)).unwrap();
        // <root><prefix><u128 listener id, up to 39 digits>.event, plus the NUL of sun_path.
        let longest = d.root_dir().to_string_lossy().len() + d.shm_prefix().len() + 39 + 6 + 1;
        assert!(longest <= 108, "socket path of {longest} bytes");
        assert_ne!(
            Domain::new("a").unwrap().tag(),
            Domain::new("b").unwrap().tag()
        );
    }

    #[test]
    fn two_domains_do_not_see_each_others_services() {
        use iceoryx2::prelude::*;
        let a = Domain::unique("iso-a");
        let b = Domain::unique("iso-b");
        let result = (|| -> Result<(), Box<dyn std::error::Error>> {
            let node_a = NodeBuilder::new()
                .config(&a.iceoryx_config()?)
                .create::<ipc::Service>()?;
            let node_b = NodeBuilder::new()
                .config(&b.iceoryx_config()?)
                .create::<ipc::Service>()?;
            // Same service name in both domains' configs: they must stay separate.
            let name: ServiceName = "delayguard/shared-name/x".try_into()?;
            let svc_a = node_a
                .service_builder(&name)
                .publish_subscribe::<u64>()
                .create()?;
            let svc_b = node_b
                .service_builder(&name)
                .publish_subscribe::<u64>()
                .create()?;
            let pub_a = svc_a.publisher_builder().create()?;
            let sub_b = svc_b.subscriber_builder().create()?;
            pub_a.send_copy(7)?;
            assert!(sub_b.receive()?.is_none());
            Ok(())
        })();
        a.remove_resources().unwrap();
        b.remove_resources().unwrap();
        result.unwrap();
        assert!(!a.root_dir().exists());
    }
}
