//! Parsers of command-line values.

/// The cores this process may use (1 when unknown).
pub(super) fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

pub(super) fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or_else(|| format!("expected WxH, got '{s}'"))?;
    let p = |v: &str| v.parse::<u32>().ok().filter(|v| *v > 0).ok_or_else(|| format!("bad size '{s}'"));
    Ok((p(w)?, p(h)?))
}

pub(super) fn parse_angles(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s}: expected AxB in degrees, e.g. 50x60"))?;
    let p = |v: &str| v.trim().parse::<f64>().map_err(|_| format!("{s}: '{v}' is not a number"));
    Ok((p(a)?, p(b)?))
}

pub(super) fn parse_weights(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("{s}: expected W_YAW,W_PITCH, e.g. 1,1"))?;
    let p = |v: &str| v.trim().parse::<f64>().map_err(|_| format!("{s}: '{v}' is not a number"));
    Ok((p(a)?, p(b)?))
}

pub(super) fn parse_board(s: &str) -> Result<(usize, usize), String> {
    let (a, b) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s}: expected COLSxROWS, e.g. 9x6"))?;
    let p = |v: &str| v.trim().parse::<usize>().ok().filter(|n| *n >= 2).ok_or_else(|| format!("{s}: '{v}' is not a count ≥ 2"));
    Ok((p(a)?, p(b)?))
}
