//! Which device torch trains on, and torch's thread count.
//!
//! CUDA needs libtorch_cuda.so in the process. Linked normally, rustc's
//! --as-needed drops it (nothing references its symbols directly), and on a
//! CPU-only install it cannot load at all (its cuBLAS/cuDNN dependencies are
//! absent). So it is opened at run time, before anything asks torch about CUDA;
//! its static initialisers then register the CUDA backend.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::OnceLock;

use anyhow::bail;
use serde::{Deserialize, Serialize};
use tch::Device;

/// Torch threads unless told otherwise: the update is per-op overhead on tiny
/// matrices; `learner bench --threads 2` ran far slower than `--threads 1` on the
/// project's 2-core VM (README, Benchmarks).
pub const DEFAULT_THREADS: usize = 1;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    /// CUDA when torch can use it, else CPU.
    #[default]
    Auto,
    Cpu,
    Cuda,
}

impl DeviceChoice {
    pub const ALL: [DeviceChoice; 3] = [DeviceChoice::Auto, DeviceChoice::Cpu, DeviceChoice::Cuda];

    pub fn name(self) -> &'static str {
        match self {
            DeviceChoice::Auto => "auto",
            DeviceChoice::Cpu => "cpu",
            DeviceChoice::Cuda => "cuda",
        }
    }

    /// The torch device; `Cuda` is an error where CUDA cannot be used.
    pub fn resolve(self) -> anyhow::Result<Device> {
        match self {
            DeviceChoice::Cpu => Ok(Device::Cpu),
            DeviceChoice::Auto => Ok(if cuda_available() { Device::Cuda(0) } else { Device::Cpu }),
            DeviceChoice::Cuda => {
                if let Err(why) = load_cuda_backend() {
                    bail!("--device cuda: CUDA is not usable ({why})");
                }
                if !tch::Cuda::is_available() {
                    bail!("--device cuda: libtorch has CUDA support but sees no CUDA device");
                }
                Ok(Device::Cuda(0))
            }
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for DeviceChoice {
    type Err = String;

    fn from_str(s: &str) -> Result<DeviceChoice, String> {
        DeviceChoice::ALL.into_iter().find(|d| d.name() == s).ok_or_else(|| {
            let valid: Vec<&str> = DeviceChoice::ALL.iter().map(|d| d.name()).collect();
            format!("unknown device '{s}' (valid: {})", valid.join(", "))
        })
    }
}

/// Device and threads, set once per process.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TorchSettings {
    pub device: DeviceChoice,
    pub threads: usize,
}

impl Default for TorchSettings {
    fn default() -> TorchSettings {
        TorchSettings { device: DeviceChoice::Auto, threads: DEFAULT_THREADS }
    }
}

impl TorchSettings {
    /// Sets torch's intra-op thread count (process-wide) and resolves the device.
    pub fn apply(self) -> anyhow::Result<Device> {
        if self.threads == 0 {
            bail!("torch threads must be at least 1");
        }
        tch::set_num_threads(i32::try_from(self.threads)?);
        self.device.resolve()
    }
}

/// Whether torch can run on CUDA here (loads the CUDA backend first).
pub fn cuda_available() -> bool {
    load_cuda_backend().is_ok() && tch::Cuda::is_available()
}

/// "cpu" / "cuda:0", for logs and JSON.
pub fn device_name(device: Device) -> String {
    match device {
        Device::Cpu => "cpu".to_string(),
        Device::Cuda(i) => format!("cuda:{i}"),
        other => format!("{other:?}").to_lowercase(),
    }
}

/// Opens libtorch_cuda.so once per process; Err says why CUDA is unusable.
pub fn load_cuda_backend() -> Result<(), String> {
    static LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let Some(dir) = option_env!("LEARNER_LIBTORCH_LIB_DIR") else {
                return Err("built without LIBTORCH, so libtorch_cuda.so cannot be located".to_string());
            };
            let path = PathBuf::from(dir).join("libtorch_cuda.so");
            if !path.exists() {
                return Err(format!("this libtorch is CPU-only (no {})", path.display()));
            }
            // RTLD_GLOBAL: torch resolves the backend's symbols through the global
            // namespace, as when libtorch.so pulls libtorch_cuda.so in itself.
            let flags = libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_GLOBAL;
            // SAFETY: loading runs libtorch_cuda's static initialisers, which only
            // register CUDA hooks with the libtorch already loaded in this process.
            match unsafe { libloading::os::unix::Library::open(Some(&path), flags) } {
                Ok(lib) => {
                    // Stays loaded for the life of the process: torch keeps
                    // pointers into it.
                    std::mem::forget(lib);
                    Ok(())
                }
                Err(e) => Err(format!("cannot load {}: {e}", path.display())),
            }
        })
        .clone()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_choice_parses_and_lists_choices() {
        for d in DeviceChoice::ALL {
            assert_eq!(d.to_string().parse::<DeviceChoice>().unwrap(), d);
        }
        assert_eq!("gpu".parse::<DeviceChoice>().unwrap_err(), "unknown device 'gpu' (valid: auto, cpu, cuda)");
    }

    #[test]
    fn auto_matches_cuda_availability_and_cuda_fails_cleanly_without_it() {
        let auto = DeviceChoice::Auto.resolve().unwrap();
        if cuda_available() {
            assert_eq!(auto, Device::Cuda(0));
            assert_eq!(DeviceChoice::Cuda.resolve().unwrap(), Device::Cuda(0));
        } else {
            assert_eq!(auto, Device::Cpu);
            let err = DeviceChoice::Cuda.resolve().unwrap_err().to_string();
            assert!(err.starts_with("--device cuda: "), "{err}");
        }
        assert_eq!(DeviceChoice::Cpu.resolve().unwrap(), Device::Cpu);
    }
}
