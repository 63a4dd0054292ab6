//! Length units of source coordinates, and reading them from the two ways files state them:
//! GeoTIFF GeoKeys (in GeoTIFF files and in the `LASF_Projection` VLRs of LAS files) and OGC
//! WKT (LAS WKT VLRs, ESRI `.prj` sidecar files). Worlds are in metres (`SPEC.md` "Units and
//! frames"), so every imported coordinate is multiplied by [`Units::metres`].

use std::fmt;
use std::str::FromStr;

/// A linear unit of source coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Units {
    /// Metre (EPSG 9001).
    Metre,
    /// International foot, exactly 0.3048 m (EPSG 9002).
    Foot,
    /// US survey foot, 1200/3937 m (EPSG 9003).
    UsSurveyFoot,
}

impl Units {
    /// Metres per unit.
    pub fn metres(self) -> f64 {
        match self {
            Units::Metre => 1.0,
            Units::Foot => 0.3048,
            Units::UsSurveyFoot => 1200.0 / 3937.0,
        }
    }

    /// Name for messages and descriptions.
    pub fn name(self) -> &'static str {
        match self {
            Units::Metre => "metre",
            Units::Foot => "international foot",
            Units::UsSurveyFoot => "US survey foot",
        }
    }

    /// The unit of an EPSG unit-of-measure code (the values of ProjLinearUnitsGeoKey).
    pub fn from_epsg(code: u16) -> Option<Units> {
        match code {
            9001 => Some(Units::Metre),
            9002 => Some(Units::Foot),
            9003 => Some(Units::UsSurveyFoot),
            _ => None,
        }
    }

    /// The unit of a conversion factor (metres per unit), as WKT `UNIT["...", factor]` gives
    /// it. The two feet differ by 2 parts per million, so the tolerance is far below that.
    pub fn from_factor(metres_per_unit: f64) -> Option<Units> {
        [Units::Metre, Units::Foot, Units::UsSurveyFoot].into_iter().find(|u| (u.metres() - metres_per_unit).abs() <= 1e-8 * u.metres())
    }
}

impl fmt::Display for Units {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Units {
    type Err = String;

    /// `m` (metre), `ft` (international foot) or `us-ft` (US survey foot); long names work too.
    fn from_str(s: &str) -> Result<Units, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "m" | "metre" | "meter" | "metres" | "meters" => Ok(Units::Metre),
            "ft" | "foot" | "feet" => Ok(Units::Foot),
            "us-ft" | "usft" | "ftus" | "us-foot" | "us-survey-foot" => Ok(Units::UsSurveyFoot),
            other => Err(format!("unknown units '{other}' (use m, ft for the international foot, or us-ft)")),
        }
    }
}

/// Units a file states for its coordinates, and where it says so.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct StatedUnits {
    pub horizontal: Units,
    pub vertical: Units,
    /// Where the file says it, for the import report (`GeoTIFF ProjLinearUnitsGeoKey = 9002`).
    pub source: String,
}

/// GeoKey ids used here (GeoTIFF 1.1 §7).
const GT_MODEL_TYPE: u16 = 1024;
const PROJ_LINEAR_UNITS: u16 = 3076;
const PROJ_LINEAR_UNIT_SIZE: u16 = 3077;
const VERTICAL_UNITS: u16 = 4099;
/// TIFF tag of GeoDoubleParams: a GeoKey whose location is this tag stores its value there.
const GEO_DOUBLE_PARAMS: u16 = 34736;

/// Looks `key` up in a GeoKeyDirectory (`[version, revision, minor, count]` then `count`
/// entries of `[key, location, count, value]`): its inline short value, or the double it
/// points to. Malformed directories yield `None` rather than an error: units then fall back
/// to the next source.
fn geokey(dir: &[u16], doubles: &[f64], key: u16) -> Option<f64> {
    let n = *dir.get(3)? as usize;
    for e in dir.get(4..)?.chunks_exact(4).take(n) {
        if e[0] == key {
            return match e[1] {
                0 => Some(f64::from(e[3])),
                GEO_DOUBLE_PARAMS => doubles.get(e[3] as usize).copied(),
                _ => None,
            };
        }
    }
    None
}

/// Whether a GeoKeyDirectory declares geographic (latitude/longitude, degree) coordinates.
pub(crate) fn geokeys_geographic(dir: &[u16], doubles: &[f64]) -> bool {
    geokey(dir, doubles, GT_MODEL_TYPE) == Some(2.0)
}

/// The raster type key (1025): `true` for PixelIsPoint, where the tie point is a pixel centre.
pub(crate) fn geokeys_pixel_is_point(dir: &[u16], doubles: &[f64]) -> bool {
    geokey(dir, doubles, 1025) == Some(2.0)
}

/// The EPSG code of the projected CRS a GeoKeyDirectory names (ProjectedCSTypeGeoKey), if
/// it names one from the registry (not user-defined).
pub(crate) fn epsg_from_geokeys(dir: &[u16], doubles: &[f64]) -> Option<u32> {
    geokey(dir, doubles, 3072).filter(|c| *c > 0.0 && *c < 32767.0).map(|c| c as u32)
}

/// The EPSG code of a WKT coordinate system: its own (outermost, so last) `AUTHORITY["EPSG",
/// "N"]` (WKT1) or `ID["EPSG",N]` (WKT2).
pub(crate) fn epsg_from_wkt(wkt: &str) -> Option<u32> {
    let upper = wkt.trim().to_ascii_uppercase();
    let at = ["AUTHORITY[\"EPSG\",", "ID[\"EPSG\","].iter().filter_map(|k| upper.rfind(k).map(|i| i + k.len())).max()?;
    let rest = &upper[at..];
    let digits: String = rest.chars().skip_while(|c| *c == '"' || c.is_whitespace()).take_while(|c| c.is_ascii_digit()).collect();
    // Only the root's own code: after it come the closing brackets of the authority and the
    // root, nothing else (a unit's or a datum's code is followed by more of the definition).
    let tail: String = rest.chars().filter(|c| !c.is_whitespace()).collect();
    let closing = tail.trim_start_matches(|c: char| c == '"' || c.is_ascii_digit());
    if closing != "]]" {
        return None;
    }
    digits.parse().ok()
}

/// The coordinate system of a GeoKeyDirectory or a WKT definition, for the geodetic reference.
pub(crate) fn crs_of(keys: Option<(&[u16], &[f64])>, wkt: Option<&str>) -> Option<crate::georef::Crs> {
    use crate::georef::Crs;
    keys.and_then(|(k, d)| epsg_from_geokeys(k, d)).map(Crs::Epsg).or_else(|| wkt.map(|w| epsg_from_wkt(w).map_or_else(|| Crs::Wkt(w.to_string()), Crs::Epsg)))
}

/// Units from GeoKeys: `Ok(None)` when the directory does not state a linear unit, an error
/// (the reason) when it states one that is not metre or foot.
pub(crate) fn units_from_geokeys(dir: &[u16], doubles: &[f64]) -> Result<Option<StatedUnits>, String> {
    let unit = |key: u16, name: &str| -> Result<Option<(Units, String)>, String> {
        let Some(code) = geokey(dir, doubles, key) else { return Ok(None) };
        if code == 32767.0 && key == PROJ_LINEAR_UNITS {
            // User-defined: the size in metres is in ProjLinearUnitSizeGeoKey.
            let size = geokey(dir, doubles, PROJ_LINEAR_UNIT_SIZE).ok_or("ProjLinearUnitsGeoKey is user-defined (32767) but ProjLinearUnitSizeGeoKey is missing")?;
            let u = Units::from_factor(size).ok_or(format!("ProjLinearUnitSizeGeoKey = {size} m per unit is neither metre nor foot"))?;
            return Ok(Some((u, format!("GeoTIFF ProjLinearUnitSizeGeoKey = {size}"))));
        }
        if code == 32767.0 || code == 0.0 {
            return Ok(None);
        }
        match Units::from_epsg(code as u16) {
            Some(u) => Ok(Some((u, format!("GeoTIFF {name} = {code}")))),
            None => Err(format!("GeoTIFF {name} = {code} is not a unit the importer knows (9001 metre, 9002 foot, 9003 US survey foot)")),
        }
    };
    let Some((h, src)) = unit(PROJ_LINEAR_UNITS, "ProjLinearUnitsGeoKey")? else { return Ok(None) };
    let v = unit(VERTICAL_UNITS, "VerticalUnitsGeoKey")?;
    let source = match &v {
        Some((_, vs)) => format!("{src}, {vs}"),
        None => src,
    };
    Ok(Some(StatedUnits { horizontal: h, vertical: v.map_or(h, |(u, _)| u), source }))
}

/// One `UNIT["name", factor ...]` of a WKT string, with its byte position.
struct WktUnit {
    at: usize,
    name: String,
    factor: f64,
}

/// Every `UNIT[` / `LENGTHUNIT[` in `wkt` whose name and factor parse.
fn wkt_units(wkt: &str) -> Vec<WktUnit> {
    let upper = wkt.to_ascii_uppercase();
    let mut out = vec![];
    let mut from = 0;
    while let Some(i) = upper[from..].find("UNIT[") {
        let at = from + i;
        from = at + 5;
        // ANGLEUNIT, SCALEUNIT, TIMEUNIT (WKT2) are never lengths; plain UNIT and LENGTHUNIT may be.
        let before = &upper[..at];
        if ["ANGLE", "SCALE", "TIME", "PARAMETRIC"].iter().any(|k| before.ends_with(k)) {
            continue;
        }
        let rest = &wkt[from..];
        let Some(q1) = rest.find('"') else { continue };
        let Some(q2) = rest[q1 + 1..].find('"') else { continue };
        let name = rest[q1 + 1..q1 + 1 + q2].to_string();
        let after = &rest[q1 + 1 + q2 + 1..];
        let num: String = after.trim_start_matches([',', ' ']).chars().take_while(|c| c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '-' | '+')).collect();
        if let Ok(factor) = num.parse::<f64>() {
            out.push(WktUnit { at, name, factor });
        }
    }
    out
}

/// Whether a WKT unit is angular (degrees and the like), which says nothing about lengths.
fn is_angular(u: &WktUnit) -> bool {
    let n = u.name.to_ascii_lowercase();
    ["degree", "radian", "grad", "gon", "arc", "second", "minute"].iter().any(|k| n.contains(k))
}

/// Units from a WKT coordinate system: the first length unit is the horizontal one (in WKT1
/// the projected unit follows the geographic CRS, whose unit is angular), and a unit inside a
/// vertical CRS (`VERT_CS`, `VERTCRS`) is the vertical one. `Ok(None)` when no length unit is
/// stated; an error when the CRS is geographic or the unit is neither metre nor foot.
pub(crate) fn units_from_wkt(wkt: &str) -> Result<Option<StatedUnits>, String> {
    let upper = wkt.to_ascii_uppercase();
    let units: Vec<WktUnit> = wkt_units(wkt).into_iter().filter(|u| !is_angular(u)).collect();
    let projected = upper.contains("PROJCS[") || upper.contains("PROJCRS[") || upper.contains("PROJECTEDCRS[");
    if !projected && (upper.trim_start().starts_with("GEOGCS[") || upper.trim_start().starts_with("GEOGCRS[") || upper.trim_start().starts_with("GEOGRAPHICCRS[")) {
        return Err("the coordinate system is geographic (latitude/longitude in degrees); reproject it to a projected CRS in metres or feet".into());
    }
    let Some(h) = units.first() else { return Ok(None) };
    let convert = |u: &WktUnit| Units::from_factor(u.factor).ok_or(format!("WKT unit \"{}\" ({} m per unit) is neither metre nor foot", u.name, u.factor));
    let horizontal = convert(h)?;
    let vert_at = ["VERT_CS[", "VERTCRS[", "VERTICALCRS["].iter().filter_map(|k| upper.find(k)).min();
    let vertical = match vert_at.and_then(|v| units.iter().find(|u| u.at > v)) {
        Some(v) if v.at != h.at => Some((convert(v)?, v)),
        _ => None,
    };
    let mut source = format!("WKT UNIT[\"{}\",{}]", h.name, h.factor);
    if let Some((_, v)) = &vertical {
        source += &format!(", vertical UNIT[\"{}\",{}]", v.name, v.factor);
    }
    Ok(Some(StatedUnits { horizontal, vertical: vertical.map_or(horizontal, |(u, _)| u), source }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epsg_codes_come_from_geokeys_and_wkt() {
        let dir = [1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 2994];
        assert_eq!(epsg_from_geokeys(&dir, &[]), Some(2994));
        assert_eq!(epsg_from_geokeys(&[1, 1, 0, 1, 3072, 0, 1, 32767], &[]), None);
        let wkt = r#"PROJCS["NAD83(HARN) / Oregon GIC Lambert (ft)",GEOGCS["NAD83(HARN)",AUTHORITY["EPSG","4152"]],UNIT["foot",0.3048,AUTHORITY["EPSG","9002"]],AUTHORITY["EPSG","2994"]]"#;
        assert_eq!(epsg_from_wkt(wkt), Some(2994));
        // A unit's code at the end is not the system's.
        assert_eq!(epsg_from_wkt(r#"PROJCS["x",UNIT["foot",0.3048,AUTHORITY["EPSG","9002"]]]"#), None);
        assert_eq!(epsg_from_wkt(r#"PROJCRS["x",ID["EPSG",32610]]"#), Some(32610));
        assert_eq!(epsg_from_wkt("LOCAL_CS[\"x\"]"), None);
    }

    #[test]
    fn parses_unit_names() {
        assert_eq!("m".parse::<Units>().unwrap(), Units::Metre);
        assert_eq!("ft".parse::<Units>().unwrap(), Units::Foot);
        assert_eq!("us-ft".parse::<Units>().unwrap(), Units::UsSurveyFoot);
        assert!("yd".parse::<Units>().unwrap_err().contains("'yd'"));
    }

    #[test]
    fn geokeys_give_linear_and_vertical_units() {
        let dir = [1, 1, 0, 3, 1024, 0, 1, 1, 3076, 0, 1, 9002, 4099, 0, 1, 9001];
        let u = units_from_geokeys(&dir, &[]).unwrap().unwrap();
        assert_eq!((u.horizontal, u.vertical), (Units::Foot, Units::Metre));
        let dir = [1, 1, 0, 1, 3076, 0, 1, 9003];
        assert_eq!(units_from_geokeys(&dir, &[]).unwrap().unwrap().vertical, Units::UsSurveyFoot);
        let dir = [1, 1, 0, 1, 3076, 0, 1, 9005];
        assert!(units_from_geokeys(&dir, &[]).unwrap_err().contains("9005"));
        let dir = [1, 1, 0, 1, 1024, 0, 1, 1];
        assert_eq!(units_from_geokeys(&dir, &[]).unwrap(), None);
        // Truncated directory: no panic, no units.
        assert_eq!(units_from_geokeys(&[1, 1, 0, 9, 3076], &[]).unwrap(), None);
        // User-defined unit with its size in the double params.
        let dir = [1, 1, 0, 2, 3076, 0, 1, 32767, 3077, 34736, 1, 0];
        assert_eq!(units_from_geokeys(&dir, &[0.3048]).unwrap().unwrap().horizontal, Units::Foot);
    }

    #[test]
    fn wkt_units_skip_degrees() {
        let wkt = r#"PROJCS["NAD83 / Oregon Lambert (ft)",GEOGCS["NAD83",DATUM["x",SPHEROID["GRS 1980",6378137,298.257222101]],PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic_2SP"],UNIT["foot",0.3048,AUTHORITY["EPSG","9002"]]]"#;
        let u = units_from_wkt(wkt).unwrap().unwrap();
        assert_eq!((u.horizontal, u.vertical), (Units::Foot, Units::Foot));
        let compd = format!(r#"COMPD_CS["x",{wkt},VERT_CS["NAVD88",VERT_DATUM["x",2005],UNIT["metre",1.0]]]"#);
        let u = units_from_wkt(&compd).unwrap().unwrap();
        assert_eq!((u.horizontal, u.vertical), (Units::Foot, Units::Metre));
        let us = r#"PROJCS["x",GEOGCS["y",UNIT["Degree",0.017453292519943295]],UNIT["Foot_US",0.3048006096012192]]"#;
        assert_eq!(units_from_wkt(us).unwrap().unwrap().horizontal, Units::UsSurveyFoot);
        assert!(units_from_wkt(r#"GEOGCS["WGS 84",UNIT["degree",0.0174532925199433]]"#).unwrap_err().contains("geographic"));
        assert!(units_from_wkt(r#"PROJCS["x",UNIT["yard",0.9144]]"#).unwrap_err().contains("yard"));
        assert_eq!(units_from_wkt("garbage").unwrap(), None);
    }
}
