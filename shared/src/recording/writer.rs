//! Writing a recording: chunked, compressed, each chunk pushed to the file as it ends.

use super::*;

/// Nanoseconds since the Unix epoch: the recording's log times.
pub fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

// ---------------------------------------------------------------------------------
// Writer
// ---------------------------------------------------------------------------------

/// Chunk compression.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// lz4 at its default (fast) level: ~0.75 GB/s, ratio ~1.7 on slabs.
    Lz4,
    /// zstd level 1 on the writing thread: ~0.43 GB/s, ratio ~1.85.
    Zstd,
}

impl Compression {
    pub fn as_str(self) -> &'static str {
        match self {
            Compression::Lz4 => "lz4",
            Compression::Zstd => "zstd",
        }
    }
}

impl std::str::FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Compression, String> {
        match s {
            "lz4" => Ok(Compression::Lz4),
            "zstd" => Ok(Compression::Zstd),
            _ => Err(format!("unknown compression {s:?}; valid choices: lz4, zstd")),
        }
    }
}

impl fmt::Display for Compression {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WriterOptions {
    pub compression: Compression,
    /// A chunk ends once this many uncompressed message bytes are in it: 2 MiB holds
    /// ~27 slabs, about half a generation of 60.
    pub chunk_bytes: u64,
    /// A chunk also ends this long after its first message, so that a killed
    /// recorder of a slow run loses at most this much.
    pub max_chunk_age: Duration,
}

impl Default for WriterOptions {
    fn default() -> WriterOptions {
        WriterOptions { compression: Compression::Lz4, chunk_bytes: 2 << 20, max_chunk_age: Duration::from_secs(5) }
    }
}

/// What a writer has written so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct WriteStats {
    pub slabs: u64,
    pub summaries: u64,
    pub populations: u64,
    /// Message payload bytes, before compression.
    pub payload_bytes: u64,
    /// Chunks ended so far (the first holds only the channel definitions).
    pub chunks: u64,
}

/// Writes an nsrl recording.
pub struct RecordingWriter<W: Write + Seek> {
    pub(super) mcap: mcap::Writer<W>,
    pub(super) channel_ids: HashMap<Channel, u16>,
    options: WriterOptions,
    /// When the open chunk got its first message, and its payload bytes so far.
    open_chunk: Option<(Instant, u64)>,
    stats: WriteStats,
}

impl RecordingWriter<BufWriter<File>> {
    /// Creates a new recording file; an existing file is never overwritten.
    pub fn create(path: &Path, info: &RunInfo, options: WriterOptions) -> Result<RecordingWriter<BufWriter<File>>> {
        let io = |source| RecordingError::Io { path: path.display().to_string(), source };
        let file = File::options().write(true).create_new(true).open(path).map_err(io)?;
        RecordingWriter::new(BufWriter::with_capacity(1 << 20, file), info, options)
    }
}

impl<W: Write + Seek> RecordingWriter<W> {
    /// Starts a recording on `w`: header, run metadata, config attachment, then the
    /// channel definitions in a first chunk of their own, pushed out at once so that
    /// even a recorder killed before its first full chunk leaves a readable file.
    pub fn new(w: W, info: &RunInfo, options: WriterOptions) -> Result<RecordingWriter<W>> {
        // Readers refuse chunks beyond MAX_RECORD_BYTES: never write one.
        if !(1..=MAX_CHUNK_TARGET_BYTES).contains(&options.chunk_bytes) {
            return Err(RecordingError::Invalid(format!(
                "chunks of {} bytes; a chunk holds 1 to {MAX_CHUNK_TARGET_BYTES} bytes of messages",
                options.chunk_bytes
            )));
        }
        let mut opts = mcap::WriteOptions::new()
            .profile(PROFILE)
            // Chunks end where this writer says (size or age), not at mcap's default size.
            .chunk_size(None);
        opts = match options.compression {
            Compression::Lz4 => opts.compression(Some(mcap::Compression::Lz4)),
            // Level 1 on this thread: mcap's default zstd-3 starts a worker per core.
            Compression::Zstd => opts.compression(Some(mcap::Compression::Zstd)).compression_level(1).compression_threads(0),
        };
        let mut mcap = opts.create(w)?;
        mcap.write_metadata(&mcap::records::Metadata { name: RUN_METADATA.into(), metadata: info.to_metadata() })?;
        if let Some(config) = &info.config_toml {
            let t = now_ns();
            mcap.attach(&mcap::Attachment {
                log_time: t,
                create_time: t,
                name: CONFIG_ATTACHMENT.into(),
                media_type: "application/toml".into(),
                data: Cow::Borrowed(config.as_bytes()),
            })?;
        }
        let algo: Algo = info.algo.parse().map_err(RecordingError::Invalid)?;
        let mut channel_ids = HashMap::new();
        for channel in Channel::ALL {
            let f = channel.format();
            let data = serde_json::to_vec(&channel.schema(algo)).expect("schemas serialise");
            let schema = mcap.add_schema(f.schema_name, f.schema_encoding, &data)?;
            channel_ids.insert(channel, mcap.add_channel(schema, f.topic, f.message_encoding, &BTreeMap::new())?);
        }
        mcap.flush()?;
        let stats = WriteStats { chunks: 1, ..WriteStats::default() };
        Ok(RecordingWriter { mcap, channel_ids, options, open_chunk: None, stats })
    }

    fn write(&mut self, channel: Channel, sequence: u32, log_time: u64, data: &[u8]) -> Result<()> {
        if data.len() > MAX_MESSAGE_BYTES {
            return Err(RecordingError::Invalid(format!(
                "a {} message of {} bytes; a recording's messages take at most {MAX_MESSAGE_BYTES}",
                channel.format().topic,
                data.len()
            )));
        }
        let header = mcap::records::MessageHeader { channel_id: self.channel_ids[&channel], sequence, log_time, publish_time: log_time };
        self.mcap.write_to_known_channel(&header, data)?;
        self.stats.payload_bytes += data.len() as u64;
        let (_, bytes) = self.open_chunk.get_or_insert((Instant::now(), 0));
        *bytes += data.len() as u64;
        if *bytes >= self.options.chunk_bytes {
            self.flush()?;
        }
        Ok(())
    }

    /// Records a slab as it is, byte for byte.
    pub fn write_slab(&mut self, slab: &TrajectorySlab, log_time: u64) -> Result<()> {
        // MCAP's message sequence is 32 bits; the header keeps the full 64.
        self.write(Channel::Slabs, slab.header.sequence as u32, log_time, slab.as_bytes())?;
        self.stats.slabs += 1;
        Ok(())
    }

    /// Records one metrics.jsonl line (a JSON object with a `generation`); returns the generation.
    pub fn write_summary(&mut self, line: &str, log_time: u64) -> Result<u32> {
        let line = line.trim();
        let generation = parse_summary(line.as_bytes()).map_err(RecordingError::Invalid)?.0;
        self.write(Channel::Generations, generation, log_time, line.as_bytes())?;
        self.stats.summaries += 1;
        Ok(generation)
    }

    /// Records a generation's population (at most [`MAX_POPULATION_MEMBERS`]).
    pub fn write_population(&mut self, run_id: u64, generation: u32, rows: &[PopulationRow], log_time: u64) -> Result<()> {
        let count = u32::try_from(rows.len()).map_err(|_| RecordingError::Invalid(format!("a population of {} members", rows.len())))?;
        let header = PopulationRecordHeader { run_id, generation, count };
        let mut data = Vec::with_capacity(std::mem::size_of::<PopulationRecordHeader>() + std::mem::size_of_val(rows));
        data.extend_from_slice(bytemuck::bytes_of(&header));
        data.extend_from_slice(bytemuck::cast_slice(rows));
        self.write(Channel::Population, generation, log_time, &data)?;
        self.stats.populations += 1;
        Ok(())
    }

    /// Ends the open chunk if it is older than [`WriterOptions::max_chunk_age`];
    /// returns whether it did.
    pub fn flush_if_due(&mut self) -> Result<bool> {
        match self.open_chunk {
            Some((since, _)) if since.elapsed() >= self.options.max_chunk_age => {
                self.flush()?;
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    /// How long until the open chunk is due, if one is open.
    pub fn chunk_due_in(&self) -> Option<Duration> {
        self.open_chunk.map(|(since, _)| self.options.max_chunk_age.saturating_sub(since.elapsed()))
    }

    /// Ends the open chunk and pushes everything written so far to the file, where
    /// it survives the writer being killed.
    pub fn flush(&mut self) -> Result<()> {
        if self.open_chunk.take().is_some() {
            self.mcap.flush()?;
            self.stats.chunks += 1;
        }
        Ok(())
    }

    pub fn stats(&self) -> WriteStats {
        self.stats
    }

    /// Ends the last chunk, writes the summary section (channels, statistics, chunk
    /// and message indexes) and the footer, flushes, and hands back the stream.
    pub fn finish(mut self) -> Result<(W, WriteStats)> {
        self.flush()?;
        self.mcap.finish()?;
        let stats = self.stats;
        let mut w = self.mcap.into_inner();
        w.flush().map_err(mcap::McapError::Io)?;
        Ok((w, stats))
    }
}
