//! Weight files: SafeTensors with PyTorch's tensor names and layouts (`map.0.weight` is
//! `[out, in]`), so `torch`/`safetensors` read them as the `state_dict` of the same network.
//! The header holds one metadata entry (`format = pt`), so the same weights always give the
//! same bytes.

use std::path::Path;

use burn::store::{BurnToPyTorchAdapter, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};

use crate::error::AgentError;
use crate::net::{NetShape, QNet};

fn store_for_save(store: SafetensorsStore) -> SafetensorsStore {
    store.clear_metadata().metadata("format", "pt").with_to_adapter(BurnToPyTorchAdapter)
}

/// The weights of `net` as SafeTensors bytes.
pub fn to_bytes(net: &QNet) -> Vec<u8> {
    let mut store = store_for_save(SafetensorsStore::from_bytes(None));
    net.save_into(&mut store).expect("saving to memory cannot fail");
    store.get_bytes().expect("a memory store holds its bytes")
}

/// Writes the weights of `net` to `path`, atomically (a scratch file renamed into place).
pub fn save(net: &QNet, path: &Path) -> Result<(), AgentError> {
    let bytes = to_bytes(net);
    atomic_write(path, &bytes)
}

/// Writes `bytes` to `path` through a scratch file in the same directory and a rename.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), AgentError> {
    use std::io::Write;
    // The world crate's error already names the file.
    cinedrone_world::file::atomic_write(path, |w| w.write_all(bytes)).map_err(AgentError::from)
}

/// Loads SafeTensors bytes into `net`, which must have exactly the file's tensors and shapes.
/// `path` names the source in errors.
pub fn load_bytes(net: &mut QNet, bytes: Vec<u8>, path: &Path) -> Result<(), AgentError> {
    check_shapes(&net.shape(), &bytes, path)?;
    let mut store = SafetensorsStore::from_bytes(Some(bytes)).with_from_adapter(PyTorchToBurnAdapter).allow_partial(true);
    let result = net.load_from(&mut store).map_err(|e| AgentError::weights(path, format!("not a valid weight file (truncated or corrupt?): {e}")))?;
    if let Some(e) = result.errors.first() {
        return Err(AgentError::weights(path, format!("does not fit the network ({} tensor(s) wrong): {e}", result.errors.len())));
    }
    if let Some((name, _)) = result.missing.first() {
        return Err(AgentError::weights(path, format!("does not fit the network: tensor '{name}' is missing ({} missing)", result.missing.len())));
    }
    if let Some(name) = result.unused.first() {
        return Err(AgentError::weights(path, format!("does not fit the network: unexpected tensor '{name}' ({} unexpected)", result.unused.len())));
    }
    // Damaged data inside a tensor passes every check above; a NaN or infinite weight is the
    // one sign of it that would otherwise make a policy act at random without a word.
    if let Some(name) = net.non_finite_tensor() {
        return Err(AgentError::weights(path, format!("tensor '{name}' holds NaN or infinite values (corrupt file?)")));
    }
    Ok(())
}

/// The tensors a network of `shape` saves, with their PyTorch shapes, in lane order.
pub fn expected_tensors(shape: &NetShape) -> Vec<(String, Vec<usize>)> {
    let mut out = vec![];
    for (lane, widths) in [("map", &shape.map), ("shot", &shape.shot), ("count", &shape.count), ("joint", &shape.joint)] {
        for (k, w) in widths.windows(2).enumerate() {
            out.push((format!("{lane}.{k}.weight"), vec![w[1], w[0]]));
            out.push((format!("{lane}.{k}.bias"), vec![w[1]]));
        }
    }
    out
}

/// Checks that the file's header holds exactly the tensors of a network of `shape`.
fn check_shapes(shape: &NetShape, bytes: &[u8], path: &Path) -> Result<(), AgentError> {
    let found = tensor_shapes(bytes, path)?;
    let expected = expected_tensors(shape);
    for (name, dims) in &expected {
        match found.iter().find(|(n, _)| n == name) {
            None => return Err(AgentError::weights(path, format!("does not fit the network: tensor '{name}' is missing"))),
            Some((_, d)) if d != dims => return Err(AgentError::weights(path, format!("does not fit the network: tensor '{name}' is {d:?} in the file, the network has {dims:?}"))),
            Some(_) => {}
        }
    }
    if let Some((name, _)) = found.iter().find(|(n, _)| !expected.iter().any(|(e, _)| e == n)) {
        return Err(AgentError::weights(path, format!("does not fit the network: unexpected tensor '{name}'")));
    }
    Ok(())
}

/// Loads a weight file into `net`.
pub fn load(net: &mut QNet, path: &Path) -> Result<(), AgentError> {
    let bytes = std::fs::read(path).map_err(|e| AgentError::io(path, e))?;
    load_bytes(net, bytes, path)
}

/// The tensor names and PyTorch shapes in a SafeTensors file's header, in file order; an
/// error if the header cannot be read.
pub fn tensor_shapes(bytes: &[u8], path: &Path) -> Result<Vec<(String, Vec<usize>)>, AgentError> {
    let bad = |why: &str| AgentError::weights(path, format!("not a valid weight file (truncated or corrupt?): {why}"));
    if bytes.len() < 8 {
        return Err(bad("shorter than a SafeTensors header"));
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    if n > bytes.len() - 8 || n > 100_000_000 {
        return Err(bad("header length past the end of the file"));
    }
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).map_err(|e| bad(&format!("header is not JSON: {e}")))?;
    let obj = header.as_object().ok_or_else(|| bad("header is not a JSON object"))?;
    let mut out = vec![];
    let mut ends = vec![];
    for (name, info) in obj {
        if name == "__metadata__" {
            continue;
        }
        let shape = info.get("shape").and_then(|s| s.as_array()).ok_or_else(|| bad(&format!("tensor '{name}' has no shape")))?;
        let shape: Vec<usize> = shape.iter().map(|d| d.as_u64().map(|d| d as usize)).collect::<Option<_>>().ok_or_else(|| bad(&format!("tensor '{name}' has a bad shape")))?;
        if let Some(end) = info.get("data_offsets").and_then(|o| o.get(1)).and_then(|e| e.as_u64()) {
            ends.push(end as usize);
        }
        out.push((name.clone(), shape));
    }
    if ends.iter().any(|&e| e > bytes.len() - 8 - n) {
        return Err(bad("tensor data past the end of the file"));
    }
    Ok(out)
}
