//! The compute device by name, as `--device` and operator params spell it.

use crate::Device;

/// A GPU backend this binary was built without: say which feature to build with.
#[allow(dead_code, reason = "unused when both GPU features are on")]
fn not_built(feature: &str) -> String {
    format!(
        "this gasflow was built without the `{feature}` backend: rebuild with `cargo build --features {feature}`"
    )
}

/// `--device`: `flex`, `wgpu`, `cuda` or `cuda:N`; a GPU name in a build without its feature
/// says which feature to build with.
pub fn parse(name: &str) -> Result<Device, String> {
    let (kind, index) = match name.split_once(':') {
        Some((k, i)) => (
            k,
            i.parse::<usize>()
                .map_err(|_| format!("`{name}`: the device index must be a number"))?,
        ),
        None => (name, 0),
    };
    match kind {
        "flex" | "cpu" => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(Default::default())),
        #[cfg(not(feature = "wgpu"))]
        "wgpu" => Err(not_built("wgpu")),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(index)),
        #[cfg(not(feature = "cuda"))]
        "cuda" => {
            let _ = index;
            Err(not_built("cuda"))
        }
        other => Err(format!(
            "unknown device `{other}`: use flex, wgpu or cuda[:N]"
        )),
    }
}
