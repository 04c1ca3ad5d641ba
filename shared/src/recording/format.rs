//! What a recording's messages mean: the layout descriptions of its Pod messages, its
//! channels and the run identity it starts with.

use super::*;

// ---------------------------------------------------------------------------------
// Layout descriptions of the Pod messages
// ---------------------------------------------------------------------------------

/// One field of a Pod message, as its schema describes it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FieldLayout {
    pub name: String,
    /// u64, u32 or f32, little-endian.
    #[serde(rename = "type")]
    pub ty: String,
    /// Byte offset from the start of the message (of the row, inside `rows`).
    pub offset: usize,
    /// Bytes the field takes.
    pub size: usize,
    /// Array dimensions, row-major; empty for a scalar.
    pub shape: Vec<usize>,
}

/// Scalar types of the Pod messages.
#[derive(Clone, Copy, Debug)]
enum Scalar {
    U64,
    U32,
    F32,
}

impl Scalar {
    fn name(self) -> &'static str {
        match self {
            Scalar::U64 => "u64",
            Scalar::U32 => "u32",
            Scalar::F32 => "f32",
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::U64 => 8,
            Scalar::U32 | Scalar::F32 => 4,
        }
    }
}

/// The slab header's fields in declaration order. Offsets follow from the order
/// because the struct is `repr(C)` Pod (no padding); the tests hold both against
/// `offset_of!`.
const SLAB_HEADER_FIELDS: [(&str, Scalar, &[usize]); 16] = [
    ("run_id", Scalar::U64, &[]),
    ("job_id", Scalar::U64, &[]),
    ("policy_id", Scalar::U64, &[]),
    ("episode_seed", Scalar::U64, &[]),
    ("sequence", Scalar::U64, &[]),
    ("generation", Scalar::U32, &[]),
    ("job_kind", Scalar::U32, &[]),
    ("env", Scalar::U32, &[]),
    ("steps", Scalar::U32, &[]),
    ("sim_id", Scalar::U32, &[]),
    ("success", Scalar::U32, &[]),
    ("final_bc", Scalar::F32, &[2]),
    ("final_torso_z", Scalar::F32, &[]),
    ("goal_distance", Scalar::F32, &[]),
    ("sim_seconds", Scalar::F32, &[]),
    ("reserved", Scalar::U32, &[]),
];

/// Lays out fields one after the other from `start`, prefixing their names.
fn sequential(prefix: &str, start: usize, fields: &[(&str, Scalar, &[usize])]) -> Vec<FieldLayout> {
    let mut offset = start;
    fields
        .iter()
        .map(|&(name, ty, shape)| {
            let size = ty.size() * shape.iter().product::<usize>();
            let f = FieldLayout { name: format!("{prefix}{name}"), ty: ty.name().into(), offset, size, shape: shape.to_vec() };
            offset += size;
            f
        })
        .collect()
}

/// Every field of a [`TrajectorySlab`]: the header's, then obs and act.
pub fn slab_fields() -> Vec<FieldLayout> {
    let [(_, header_at, _), (obs_name, obs_at, obs_size), (act_name, act_at, act_size)] = slab_layout();
    let mut fields = sequential("header.", header_at, &SLAB_HEADER_FIELDS);
    fields.push(FieldLayout { name: obs_name.into(), ty: "f32".into(), offset: obs_at, size: obs_size, shape: vec![EPISODE_STEPS + 1, OBS_DIM] });
    fields.push(FieldLayout { name: act_name.into(), ty: "f32".into(), offset: act_at, size: act_size, shape: vec![EPISODE_STEPS, ACT_DIM] });
    fields
}

/// The `/nsrl/slabs` schema's data: the slab's layout as JSON.
pub fn slab_schema() -> Value {
    let kinds: BTreeMap<String, &str> = JobKind::ALL
        .into_iter()
        .map(|k| ((k as u32).to_string(), k.name()))
        .collect();
    let envs: BTreeMap<String, &str> = EnvName::ALL.into_iter().map(|e| (env_code(e).to_string(), e.as_str())).collect();
    json!({
        "type": SLAB_TYPE_NAME,
        "byte_order": "little",
        "size": std::mem::size_of::<TrajectorySlab>(),
        "fields": slab_fields(),
        "codes": { "header.job_kind": kinds, "header.env": envs },
        "notes": "One evaluated episode. obs[t] is the observation before action act[t]; s' of transition t is obs[t + 1]. \
                  header.final_bc is the behaviour characteristic: the final torso (x, y). header.sequence counts per sim \
                  (header.sim_id) from 0: gaps mean the recorder lost slabs.",
    })
}

/// The fixed part of a `/nsrl/population` message; `count` [`PopulationRow`]s follow.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct PopulationRecordHeader {
    pub run_id: u64,
    pub generation: u32,
    pub count: u32,
}

/// One member of a recorded population: its policy id (as in the slabs'
/// `header.policy_id`) and its weights in `shared::policy`'s flat layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct PopulationRow {
    pub policy_id: u64,
    pub params: [f32; PARAM_COUNT],
}

const POPULATION_HEADER_FIELDS: [(&str, Scalar, &[usize]); 3] =
    [("run_id", Scalar::U64, &[]), ("generation", Scalar::U32, &[]), ("count", Scalar::U32, &[])];
const POPULATION_ROW_FIELDS: [(&str, Scalar, &[usize]); 2] = [("policy_id", Scalar::U64, &[]), ("params", Scalar::F32, &[PARAM_COUNT])];

/// Fields of [`PopulationRecordHeader`] and of one [`PopulationRow`] (offsets within the row).
pub fn population_fields() -> (Vec<FieldLayout>, Vec<FieldLayout>) {
    (sequential("", 0, &POPULATION_HEADER_FIELDS), sequential("", 0, &POPULATION_ROW_FIELDS))
}

/// The `/nsrl/population` schema's data: its layout as JSON.
pub fn population_schema() -> Value {
    let (header, row) = population_fields();
    json!({
        "type": POPULATION_SCHEMA_NAME,
        "byte_order": "little",
        "header_size": std::mem::size_of::<PopulationRecordHeader>(),
        "fields": header,
        "rows": {
            "offset": std::mem::size_of::<PopulationRecordHeader>(),
            "count_field": "count",
            "row_size": std::mem::size_of::<PopulationRow>(),
            "fields": row,
        },
        "notes": "A generation's population after its GA step. params is the policy MLP 30-64-64-8 flat: W1[30x64], b1[64], \
                  W2[64x64], b2[64], W3[64x8], b3[8], each W row-major with one row per input.",
    })
}


// ---------------------------------------------------------------------------------
// Channels
// ---------------------------------------------------------------------------------

/// The channels of a recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Channel {
    Slabs,
    Generations,
    Population,
}

/// How a channel is named and encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChannelFormat {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub schema_encoding: &'static str,
    pub message_encoding: &'static str,
}

impl Channel {
    pub const ALL: [Channel; 3] = [Channel::Slabs, Channel::Generations, Channel::Population];

    pub fn format(self) -> ChannelFormat {
        match self {
            Channel::Slabs => ChannelFormat { topic: SLAB_TOPIC, schema_name: SLAB_TYPE_NAME, schema_encoding: POD_ENCODING, message_encoding: POD_ENCODING },
            Channel::Generations => {
                ChannelFormat { topic: SUMMARY_TOPIC, schema_name: SUMMARY_SCHEMA_NAME, schema_encoding: "jsonschema", message_encoding: "json" }
            }
            Channel::Population => ChannelFormat {
                topic: POPULATION_TOPIC,
                schema_name: POPULATION_SCHEMA_NAME,
                schema_encoding: POD_ENCODING,
                message_encoding: POD_ENCODING,
            },
        }
    }

    /// The schema's data as this build writes it for a run of `algo` (the summaries'
    /// fields depend on the search method).
    pub fn schema(self, algo: Algo) -> Value {
        self.pod_layout().unwrap_or_else(|| crate::run_dir::summary_schema(algo))
    }

    /// The layout description of a Pod channel; None for the JSON summaries.
    pub(super) fn pod_layout(self) -> Option<Value> {
        match self {
            Channel::Slabs => Some(slab_schema()),
            Channel::Generations => None,
            Channel::Population => Some(population_schema()),
        }
    }

    pub(super) fn known_list() -> String {
        Channel::ALL
            .iter()
            .map(|c| {
                let f = c.format();
                format!("{} ({} / {})", f.topic, f.schema_name, f.schema_encoding)
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
}

// ---------------------------------------------------------------------------------
// Run identity
// ---------------------------------------------------------------------------------

/// Who made a recording: the `nsrl.run` metadata record and the config.toml attachment.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct RunInfo {
    pub run_id: String,
    pub env: String,
    pub algo: String,
    pub preset: String,
    pub seed: u64,
    pub generations: u32,
    /// The run's config.toml, verbatim.
    pub config_toml: Option<String>,
}

impl RunInfo {
    pub fn from_config(cfg: &RunConfig) -> RunInfo {
        RunInfo {
            run_id: cfg.run.run_id.clone(),
            env: cfg.run.env.as_str().into(),
            algo: cfg.run.algo.as_str().into(),
            preset: cfg.run.preset.clone(),
            seed: cfg.run.seed,
            generations: cfg.run.generations,
            config_toml: toml::to_string_pretty(cfg).ok(),
        }
    }

    pub(super) fn to_metadata(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("run_id".to_string(), self.run_id.clone()),
            ("env".to_string(), self.env.clone()),
            ("algo".to_string(), self.algo.clone()),
            ("preset".to_string(), self.preset.clone()),
            ("seed".to_string(), self.seed.to_string()),
            ("generations".to_string(), self.generations.to_string()),
        ])
    }

    pub(super) fn from_metadata(map: &BTreeMap<String, String>) -> RunInfo {
        let get = |k: &str| map.get(k).cloned().unwrap_or_default();
        RunInfo {
            run_id: get("run_id"),
            env: get("env"),
            algo: get("algo"),
            preset: get("preset"),
            seed: get("seed").parse().unwrap_or(0),
            generations: get("generations").parse().unwrap_or(0),
            config_toml: None,
        }
    }

    /// The run's full configuration, where the recording carries its config.toml.
    pub fn config(&self) -> Option<anyhow::Result<RunConfig>> {
        self.config_toml.as_ref().map(|text| {
            let cfg: RunConfig = toml::from_str(text).map_err(|e| anyhow::anyhow!("the recording's config.toml: {e}"))?;
            cfg.validate()?;
            Ok(cfg)
        })
    }
}
