//! Reading a recording, complete or cut short, trusting no length in the file.

use super::*;

// ---------------------------------------------------------------------------------
// Reader
// ---------------------------------------------------------------------------------

/// The bytes of a recording: the file mapped, or a buffer.
enum Bytes {
    Mapped(memmap2::Mmap),
    Owned(Vec<u8>),
}

impl std::ops::Deref for Bytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            Bytes::Mapped(m) => m,
            Bytes::Owned(v) => v,
        }
    }
}

/// What the top-level scan of a file found.
#[derive(Clone, Debug)]
struct Scan {
    /// End of the last complete record of the data section.
    data_end: usize,
    /// The file ends with its summary, footer and closing magic.
    complete: bool,
    /// The data section ended with its DataEnd record (only the summary may be cut).
    data_whole: bool,
    run: Option<RunInfo>,
    config_toml: Option<String>,
    profile: String,
}

/// An open recording, complete or cut short.
pub struct Recording {
    bytes: Bytes,
    path: String,
    scan: Scan,
}

/// A recorded slab and when the recorder received it.
pub struct RecordedSlab {
    pub log_time: u64,
    pub slab: Box<TrajectorySlab>,
}

/// A recorded metrics.jsonl line.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedSummary {
    pub log_time: u64,
    pub generation: u32,
    /// The line as the evolver wrote it (key order kept).
    pub line: String,
    pub fields: serde_json::Map<String, Value>,
}

impl RecordedSummary {
    /// A numeric field; None where it is absent or null.
    pub fn number(&self, key: &str) -> Option<f64> {
        self.fields.get(key).and_then(Value::as_f64)
    }
}

/// A recorded population.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedPopulation {
    pub log_time: u64,
    pub run_id: u64,
    pub generation: u32,
    pub members: Vec<PopulationRow>,
}

/// One message of a recording.
pub enum Entry {
    Slab(RecordedSlab),
    Summary(RecordedSummary),
    Population(RecordedPopulation),
}

/// How much of a recording could be read.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct RecoveryReport {
    pub path: String,
    /// The file was closed properly (summary, index and footer are there).
    pub complete: bool,
    pub file_bytes: u64,
    /// The whole file when complete; else the bytes up to the end of the last
    /// complete record of the data section.
    pub recovered_bytes: u64,
    /// Bytes after that: an unfinished chunk (or cut summary) of a killed recorder.
    pub lost_bytes: u64,
    pub chunks: u64,
    pub messages: u64,
    pub slabs: u64,
    pub summaries: u64,
    pub populations: u64,
}

impl fmt::Display for RecoveryReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = format!(
            "{} chunks, {} messages ({} slabs, {} generation summaries, {} populations)",
            self.chunks, self.messages, self.slabs, self.summaries, self.populations
        );
        if self.complete {
            write!(f, "{}: complete, {what}, {} bytes", self.path, self.file_bytes)
        } else {
            write!(
                f,
                "{}: not closed (its recorder was killed or is still writing): recovered {what} from the first {} of {} bytes; \
                 the last {} bytes (an unfinished chunk or index) are lost",
                self.path, self.recovered_bytes, self.file_bytes, self.lost_bytes
            )
        }
    }
}

/// Reads a little-endian u64 at `at`.
fn le_u64(buf: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(buf[at..at + 8].try_into().expect("8 bytes"))
}

/// The bytes of the first 8, printable where they are.
fn describe_start(buf: &[u8]) -> String {
    if buf.is_empty() {
        return "the file is empty".into();
    }
    let head = &buf[..buf.len().min(8)];
    let hex: Vec<String> = head.iter().map(|b| format!("{b:02x}")).collect();
    let text: String = head.iter().map(|&b| if (0x20..0x7f).contains(&b) { b as char } else { '.' }).collect();
    format!("it starts with bytes {} ({text:?}), not the MCAP magic 89 4d 43 41 50 30 0d 0a", hex.join(" "))
}

impl Recording {
    /// Opens a recording file: a closed one, or one a killed recorder left, which
    /// reads up to its last complete chunk ([`Recording::check`] says how much).
    /// A file that is not MCAP, or whose channels are not nsrl's (or have another
    /// build's layout), is an error naming what is wrong.
    pub fn open(path: &Path) -> Result<Recording> {
        let name = path.display().to_string();
        let io = |source| RecordingError::Io { path: name.clone(), source };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let bytes = if len == 0 {
            Bytes::Owned(Vec::new())
        } else {
            // SAFETY: the map is read-only. A recorder still writing the file only
            // appends past the mapped length, which this map does not see; nothing in
            // nsrl shrinks a recording while it is read.
            Bytes::Mapped(unsafe { memmap2::Mmap::map(&file) }.map_err(io)?)
        };
        Recording::from_parts(bytes, name)
    }

    /// A recording held in memory; `name` stands for the path in messages.
    pub fn from_bytes(bytes: Vec<u8>, name: &str) -> Result<Recording> {
        Recording::from_parts(Bytes::Owned(bytes), name.to_string())
    }

    fn from_parts(bytes: Bytes, path: String) -> Result<Recording> {
        if bytes.len() < mcap::MAGIC.len() || &bytes[..mcap::MAGIC.len()] != mcap::MAGIC {
            return Err(RecordingError::NotMcap { detail: describe_start(&bytes), path });
        }
        let scan = scan(&bytes, &path)?;
        let rec = Recording { bytes, path, scan };
        // Channel definitions come before the first message: reading up to it finds a
        // foreign or mismatched channel now, before a tool acts on the file.
        // (A bad message itself is left to whoever reads it.)
        match rec.entries().next() {
            Some(Err(RecordingError::BadMessage { .. })) | Some(Ok(_)) | None => Ok(rec),
            Some(Err(e)) => Err(e),
        }
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    /// Whether the file was closed properly.
    pub fn is_complete(&self) -> bool {
        self.scan.complete
    }

    /// How many of the file's first bytes will not change: the whole file once it is
    /// closed; while it is written, up to the end of its last complete record (the
    /// writer patches a chunk's header once the chunk is whole, so what lies past it
    /// may still be rewritten). A copy of that much is a readable recording.
    pub fn settled_len(&self) -> usize {
        if self.scan.complete {
            self.bytes.len()
        } else {
            self.scan.data_end
        }
    }

    /// The MCAP header's profile ("nsrl" for recordings the recorder wrote).
    pub fn profile(&self) -> &str {
        &self.scan.profile
    }

    /// The run that made the recording, with its config.toml when it was attached.
    pub fn run_info(&self) -> Option<RunInfo> {
        self.scan.run.clone().map(|r| RunInfo { config_toml: self.scan.config_toml.clone(), ..r })
    }

    /// Every message, in file order (the order the recorder received them).
    pub fn entries(&self) -> Entries<'_> {
        Entries {
            rec: self,
            pos: mcap::MAGIC.len(),
            chunk: None,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            chunks: 0,
            messages: 0,
            failed: false,
        }
    }

    pub fn slabs(&self) -> impl Iterator<Item = Result<RecordedSlab>> + '_ {
        self.entries().filter_map(|e| match e {
            Ok(Entry::Slab(s)) => Some(Ok(s)),
            Ok(_) => None,
            Err(e) => Some(Err(e)),
        })
    }

    pub fn summaries(&self) -> impl Iterator<Item = Result<RecordedSummary>> + '_ {
        self.entries().filter_map(|e| match e {
            Ok(Entry::Summary(s)) => Some(Ok(s)),
            Ok(_) => None,
            Err(e) => Some(Err(e)),
        })
    }

    pub fn populations(&self) -> impl Iterator<Item = Result<RecordedPopulation>> + '_ {
        self.entries().filter_map(|e| match e {
            Ok(Entry::Population(p)) => Some(Ok(p)),
            Ok(_) => None,
            Err(e) => Some(Err(e)),
        })
    }

    /// Reads every message (decompressing every chunk) and says how much of the
    /// file was readable and how much at its end was lost.
    pub fn check(&self) -> Result<RecoveryReport> {
        let mut report = RecoveryReport {
            path: self.path.clone(),
            complete: self.scan.complete,
            file_bytes: self.bytes.len() as u64,
            recovered_bytes: self.scan.data_end as u64,
            lost_bytes: 0,
            chunks: 0,
            messages: 0,
            slabs: 0,
            summaries: 0,
            populations: 0,
        };
        let mut entries = self.entries();
        for entry in entries.by_ref() {
            match entry? {
                Entry::Slab(_) => report.slabs += 1,
                Entry::Summary(_) => report.summaries += 1,
                Entry::Population(_) => report.populations += 1,
            }
        }
        report.chunks = entries.chunks;
        report.messages = entries.messages;
        if self.scan.complete {
            report.recovered_bytes = report.file_bytes;
        } else {
            report.lost_bytes = report.file_bytes - report.recovered_bytes;
        }
        Ok(report)
    }
}

/// A record's opcode and u64 length, before its body.
const RECORD_PREFIX: usize = 9;
/// The footer record's body: summary start, summary offset start, summary CRC.
const FOOTER_BODY: u64 = 20;

/// Where the footer record starts and the summary offsets it holds, if the file ends
/// as a closed MCAP file does: a footer record, then the magic.
fn closing(buf: &[u8]) -> Option<(usize, u64, u64)> {
    let footer_at = buf.len().checked_sub(mcap::MAGIC.len() + RECORD_PREFIX + FOOTER_BODY as usize)?;
    if footer_at < mcap::MAGIC.len() || !buf.ends_with(mcap::MAGIC) || buf[footer_at] != op::FOOTER || le_u64(buf, footer_at + 1) != FOOTER_BODY {
        return None;
    }
    Some((footer_at, le_u64(buf, footer_at + RECORD_PREFIX), le_u64(buf, footer_at + RECORD_PREFIX + 8)))
}

/// Walks the file's top-level records (headers only; chunks are not decompressed)
/// to find where the readable data ends and whether the file was closed.
fn scan(buf: &[u8], path: &str) -> Result<Scan> {
    let mut s = Scan {
        data_end: mcap::MAGIC.len(),
        complete: false,
        data_whole: false,
        run: None,
        config_toml: None,
        profile: String::new(),
    };
    let closed = closing(buf);
    let mut pos = mcap::MAGIC.len();
    // A record is an opcode, a u64 length and that many bytes; one that does not fit
    // in the file is where a killed writer stopped (an unfinished chunk's length is
    // still the placeholder u64::MAX), unless the file was closed after it.
    while buf.len() - pos >= RECORD_PREFIX {
        let opcode = buf[pos];
        let len = le_u64(buf, pos + 1);
        let damaged = |detail: String| RecordingError::Damaged { path: path.to_string(), offset: pos, detail };
        let left = buf.len() - pos - RECORD_PREFIX;
        if len > left as u64 {
            if closed.is_some() {
                return Err(damaged(format!("a record (opcode {opcode:#04x}) claims {len} bytes, the file has {left} after it, yet the file was closed")));
            }
            break;
        }
        if len > MAX_RECORD_BYTES {
            return Err(damaged(format!("a record (opcode {opcode:#04x}) claims {len} bytes; a recording's records take at most {MAX_RECORD_BYTES}")));
        }
        let body = &buf[pos + RECORD_PREFIX..pos + RECORD_PREFIX + len as usize];
        match opcode {
            op::HEADER => {
                if let Record::Header(h) = parse(opcode, body).map_err(damaged)? {
                    s.profile = h.profile;
                }
            }
            op::METADATA => {
                if let Record::Metadata(m) = parse(opcode, body).map_err(damaged)? {
                    if m.name == RUN_METADATA {
                        s.run = Some(RunInfo::from_metadata(&m.metadata));
                    }
                }
            }
            op::ATTACHMENT => {
                if let Record::Attachment { header, data, .. } = parse(opcode, body).map_err(damaged)? {
                    if header.name == CONFIG_ATTACHMENT {
                        s.config_toml = Some(String::from_utf8_lossy(&data).into_owned());
                    }
                }
            }
            op::DATA_END => {
                s.data_whole = true;
                s.data_end = pos;
                break;
            }
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::CHUNK | op::MESSAGE_INDEX => {}
            // MCAP lets readers skip records they do not know; nsrl writes none, so one
            // here is a damaged opcode, and skipping it would drop its messages unseen.
            _ => return Err(damaged(format!("a record with opcode {opcode:#04x}, which an MCAP data section never holds"))),
        }
        pos += RECORD_PREFIX + len as usize;
        s.data_end = pos;
    }
    if let (true, Some((footer_at, summary_start, summary_offset_start))) = (s.data_whole, closed) {
        // Other MCAP readers seek to these offsets: they must lie between the data's
        // end and the footer (0 says there is none).
        let within = |at: u64, from: usize| at == 0 || (from as u64..=footer_at as u64).contains(&at);
        if !within(summary_start, s.data_end) || !within(summary_offset_start, s.data_end.max(summary_start as usize)) {
            return Err(RecordingError::Damaged {
                path: path.to_string(),
                offset: footer_at,
                detail: format!(
                    "the footer puts the summary at byte {summary_start} and its offsets at byte {summary_offset_start}, \
                     outside bytes {}..{footer_at} between the data's end and the footer",
                    s.data_end
                ),
            });
        }
        s.complete = true;
    }
    Ok(s)
}

/// Parses a record's body, first checking that every length prefix inside it fits
/// in the body: mcap's parser reserves what a string's prefix claims (up to 4 GiB)
/// and slices by what an attachment claims, before it finds them short.
fn parse(opcode: u8, body: &[u8]) -> std::result::Result<Record<'_>, String> {
    let mut f = Fields { body, at: 0 };
    match opcode {
        op::HEADER => {
            f.string("profile")?;
            f.string("library")?;
        }
        op::SCHEMA => {
            f.need(2, "schema id")?;
            f.string("schema name")?;
            f.string("schema encoding")?;
            f.bytes(4, "schema data")?;
        }
        op::CHANNEL => {
            f.need(4, "channel and schema ids")?;
            f.string("topic")?;
            f.string("message encoding")?;
            f.map("channel metadata")?;
        }
        op::MESSAGE => f.need(MESSAGE_HEADER_BYTES, "message header")?,
        op::CHUNK => {
            f.need(CHUNK_FIXED_BYTES, "chunk header")?;
            f.string("chunk compression")?;
            f.bytes(8, "chunk data")?;
        }
        op::METADATA => {
            f.string("metadata name")?;
            f.map("metadata")?;
        }
        op::ATTACHMENT => {
            f.need(16, "attachment times")?;
            f.string("attachment name")?;
            f.string("attachment media type")?;
            f.bytes(8, "attachment data")?;
            f.need(4, "attachment CRC")?;
        }
        _ => {}
    }
    mcap::parse_record(opcode, body).map_err(|e| format!("{} record: {e}", opcode_name(opcode)))
}

/// A message record's fixed part: channel id u16, sequence u32, log and publish times u64.
const MESSAGE_HEADER_BYTES: u64 = 2 + 4 + 8 + 8;
/// A chunk header's part before its compression string: start and end times, uncompressed size (u64), CRC (u32).
const CHUNK_FIXED_BYTES: u64 = 8 + 8 + 8 + 4;

fn opcode_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::METADATA => "metadata",
        op::ATTACHMENT => "attachment",
        _ => "a",
    }
}

/// A walk over a record body's fields that checks each length prefix against what is left.
struct Fields<'a> {
    body: &'a [u8],
    at: usize,
}

impl Fields<'_> {
    /// Steps over `n` bytes of `what`.
    fn need(&mut self, n: u64, what: &str) -> std::result::Result<(), String> {
        let left = self.body.len() - self.at;
        if n > left as u64 {
            return Err(format!("its {what} ({n} bytes) runs past the end of the record ({left} bytes left)"));
        }
        self.at += n as usize;
        Ok(())
    }

    /// Steps over a length prefix of `prefix` bytes (4 or 8, little-endian) and what it claims.
    fn bytes(&mut self, prefix: usize, what: &str) -> std::result::Result<(), String> {
        self.need(prefix as u64, what)?;
        let mut le = [0u8; 8];
        le[..prefix].copy_from_slice(&self.body[self.at - prefix..self.at]);
        self.need(u64::from_le_bytes(le), what)
    }

    fn string(&mut self, what: &str) -> std::result::Result<(), String> {
        self.bytes(4, what)
    }

    /// A map of strings: its byte length, then keys and values, read as mcap does
    /// (until the byte length is reached, each string checked against the record's end).
    fn map(&mut self, what: &str) -> std::result::Result<(), String> {
        self.need(4, what)?;
        let len = u32::from_le_bytes(self.body[self.at - 4..self.at].try_into().expect("4 bytes")) as usize;
        let end = self.at + len;
        while self.at < end {
            self.string(what)?;
            self.string(what)?;
        }
        Ok(())
    }
}

/// The records of one chunk, decompressed by mcap's sans-io reader with every length
/// bounded by the chunk's own sizes (mcap's `ChunkReader` bounds none: a record inside
/// a chunk that claims 2^62 bytes makes it allocate them).
struct ChunkRecords<'a> {
    reader: mcap::sans_io::LinearReader,
    /// What of the chunk record (opcode, length, body) the reader has not taken yet.
    input: &'a [u8],
}

impl<'a> ChunkRecords<'a> {
    /// `record`: the whole chunk record; `body`: its body.
    fn new(record: &'a [u8], body: &[u8]) -> std::result::Result<ChunkRecords<'a>, String> {
        let Record::Chunk { header, data } = parse(op::CHUNK, body)? else { unreachable!("a chunk opcode parses to a chunk") };
        if header.uncompressed_size > MAX_RECORD_BYTES {
            return Err(format!("a chunk claims {} bytes decompressed; a recording's chunks hold at most {MAX_RECORD_BYTES}", header.uncompressed_size));
        }
        // Bytes after the compressed data are allowed by MCAP, never written by nsrl;
        // refusing them keeps records inside a chunk from reaching past its data.
        let header_bytes = CHUNK_FIXED_BYTES as usize + 4 + header.compression.len() + 8;
        let padding = body.len() - header_bytes - data.len();
        if padding > 0 {
            return Err(format!("a chunk's record holds {padding} bytes past its {} bytes of data", data.len()));
        }
        if header.compression.is_empty() && header.uncompressed_size != header.compressed_size {
            return Err(format!("an uncompressed chunk of {} bytes claims {} bytes of records", header.compressed_size, header.uncompressed_size));
        }
        // Nothing in a chunk is longer than the chunk, compressed or not.
        let limit = header.uncompressed_size.max(body.len() as u64) as usize;
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            // The whole chunk is decompressed and its CRC checked before any message of
            // it is taken: a damaged chunk gives none.
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit);
        Ok(ChunkRecords { reader: mcap::sans_io::LinearReader::new_with_options(options), input: record })
    }

    /// The chunk's next schema, channel or message record (others are skipped).
    fn next(&mut self) -> Option<std::result::Result<Record<'static>, String>> {
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                    // Handing over nothing says the chunk ended.
                    let n = need.min(self.input.len());
                    self.reader.insert(n).copy_from_slice(&self.input[..n]);
                    self.reader.notify_read(n);
                    self.input = &self.input[n..];
                }
                Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => {
                    if matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                        return Some(parse(opcode, data).map(Record::into_owned));
                    }
                }
                Err(e) => return Some(Err(format!("chunk: {e}"))),
            }
        }
        None
    }
}

/// The messages of a recording, in file order. Stops at the end of the data, or at
/// the last complete chunk of a file that was not closed.
pub struct Entries<'a> {
    rec: &'a Recording,
    pos: usize,
    /// The chunk being read, and where its record starts.
    chunk: Option<(ChunkRecords<'a>, usize)>,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    /// What each channel id of the file stands for.
    channels: HashMap<u16, Channel>,
    chunks: u64,
    messages: u64,
    failed: bool,
}

impl<'a> Entries<'a> {
    /// Chunks read so far.
    pub fn chunks(&self) -> u64 {
        self.chunks
    }

    /// Messages read so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    fn path(&self) -> String {
        self.rec.path.clone()
    }

    /// Takes one record (from a chunk or the top level); Some for a message.
    fn handle(&mut self, record: Record<'_>) -> Result<Option<Entry>> {
        match record {
            Record::Schema { header, data } => {
                self.schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
                Ok(None)
            }
            Record::Channel(c) => {
                let channel = self.classify(&c)?;
                self.channels.insert(c.id, channel);
                Ok(None)
            }
            Record::Message { header, data } => {
                let Some(channel) = self.channels.get(&header.channel_id).copied() else {
                    return Err(RecordingError::Invalid(format!(
                        "{}: a message refers to channel {}, which was never defined",
                        self.rec.path, header.channel_id
                    )));
                };
                self.messages += 1;
                self.decode(channel, header.log_time, &data).map(Some)
            }
            _ => Ok(None),
        }
    }

    /// Which nsrl channel a channel record is; an error naming it if none.
    fn classify(&self, c: &mcap::records::Channel) -> Result<Channel> {
        let (schema, schema_encoding, data) = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
        let unknown = || RecordingError::UnknownChannel {
            path: self.path(),
            channel: Box::new(ForeignChannel {
                topic: c.topic.clone(),
                schema: schema.clone(),
                schema_encoding: schema_encoding.clone(),
                message_encoding: c.message_encoding.clone(),
            }),
        };
        let channel = Channel::ALL
            .into_iter()
            .find(|ch| {
                let f = ch.format();
                f.topic == c.topic && f.schema_name == schema && f.schema_encoding == schema_encoding && f.message_encoding == c.message_encoding
            })
            .ok_or_else(unknown)?;
        // The Pod layouts must be this build's; the JSON Schema may grow keys freely.
        if let Some(ours) = channel.pod_layout() {
            let theirs: Value = serde_json::from_slice(&data).map_err(|e| RecordingError::LayoutMismatch {
                path: self.path(),
                schema: schema.clone(),
                detail: format!("its layout description is not JSON: {e}"),
            })?;
            if let Some(detail) = layout_difference(&theirs, &ours) {
                return Err(RecordingError::LayoutMismatch { path: self.path(), schema, detail });
            }
        }
        Ok(channel)
    }

    fn decode(&self, channel: Channel, log_time: u64, data: &[u8]) -> Result<Entry> {
        let bad = |detail: String| RecordingError::BadMessage { path: self.path(), topic: channel.format().topic.into(), log_time, detail };
        match channel {
            Channel::Slabs => {
                let size = std::mem::size_of::<TrajectorySlab>();
                if data.len() != size {
                    return Err(bad(format!("{} bytes, a slab is {size}", data.len())));
                }
                // Message data sits at any byte offset in the decompressed chunk: copy it
                // (what bytemuck::pod_read_unaligned does) into a box, not onto the stack.
                let mut slab: Box<TrajectorySlab> = bytemuck::zeroed_box();
                bytemuck::bytes_of_mut(&mut *slab).copy_from_slice(data);
                Ok(Entry::Slab(RecordedSlab { log_time, slab }))
            }
            Channel::Generations => {
                let (generation, fields) = parse_summary(data).map_err(bad)?;
                let line = String::from_utf8_lossy(data).into_owned();
                Ok(Entry::Summary(RecordedSummary { log_time, generation, line, fields }))
            }
            Channel::Population => {
                let head = std::mem::size_of::<PopulationRecordHeader>();
                let row = std::mem::size_of::<PopulationRow>();
                if data.len() < head {
                    return Err(bad(format!("{} bytes, shorter than its {head}-byte header", data.len())));
                }
                let header: PopulationRecordHeader = bytemuck::pod_read_unaligned(&data[..head]);
                let expected = head + header.count as usize * row;
                if data.len() != expected {
                    return Err(bad(format!("{} bytes, {} members take {expected}", data.len(), header.count)));
                }
                let members = data[head..].chunks_exact(row).map(bytemuck::pod_read_unaligned::<PopulationRow>).collect();
                Ok(Entry::Population(RecordedPopulation { log_time, run_id: header.run_id, generation: header.generation, members }))
            }
        }
    }

    fn next_record(&mut self) -> Option<Result<Option<Entry>>> {
        if let Some((chunk, at)) = &mut self.chunk {
            match chunk.next() {
                Some(Ok(record)) => return Some(self.handle(record)),
                Some(Err(detail)) => {
                    let offset = *at;
                    return Some(Err(RecordingError::Damaged { path: self.path(), offset, detail }));
                }
                None => {
                    self.chunk = None;
                    self.chunks += 1;
                }
            }
        }
        let rec: &'a Recording = self.rec;
        let buf: &'a [u8] = &rec.bytes;
        if self.pos >= rec.scan.data_end {
            return None;
        }
        // The scan checked that every record before data_end is whole and within MAX_RECORD_BYTES.
        let at = self.pos;
        let opcode = buf[at];
        let end = at + RECORD_PREFIX + le_u64(buf, at + 1) as usize;
        let body = &buf[at + RECORD_PREFIX..end];
        self.pos = end;
        let damaged = |detail| RecordingError::Damaged { path: rec.path.clone(), offset: at, detail };
        match opcode {
            op::CHUNK => match ChunkRecords::new(&buf[at..end], body) {
                Ok(reader) => {
                    self.chunk = Some((reader, at));
                    Some(Ok(None))
                }
                Err(e) => Some(Err(damaged(e))),
            },
            op::SCHEMA | op::CHANNEL | op::MESSAGE => match parse(opcode, body) {
                Ok(record) => Some(self.handle(record)),
                Err(e) => Some(Err(damaged(e))),
            },
            // Indexes, metadata and the like: nothing a reader of messages needs.
            _ => Some(Ok(None)),
        }
    }
}

impl Iterator for Entries<'_> {
    type Item = Result<Entry>;

    fn next(&mut self) -> Option<Result<Entry>> {
        if self.failed {
            return None;
        }
        loop {
            match self.next_record()? {
                Ok(Some(entry)) => return Some(Ok(entry)),
                Ok(None) => continue,
                Err(e) => {
                    // After an error the position is not trustworthy: end here.
                    self.failed = true;
                    return Some(Err(e));
                }
            }
        }
    }
}

/// Where two layout descriptions differ, if they do: the first field that does.
fn layout_difference(theirs: &Value, ours: &Value) -> Option<String> {
    if theirs == ours {
        return None;
    }
    let fields = |v: &Value| -> Vec<Value> { v.get("fields").and_then(Value::as_array).cloned().unwrap_or_default() };
    let (a, b) = (fields(theirs), fields(ours));
    for i in 0..a.len().max(b.len()) {
        match (a.get(i), b.get(i)) {
            (Some(x), Some(y)) if x == y => continue,
            (x, y) => {
                let show = |v: Option<&Value>| v.map_or("nothing".to_string(), |v| v.to_string());
                return Some(format!("field {i}: the file has {}, this build {}", show(x), show(y)));
            }
        }
    }
    for key in ["type", "size", "header_size", "rows", "byte_order"] {
        if theirs.get(key) != ours.get(key) {
            return Some(format!("{key:?}: the file has {}, this build {}", theirs.get(key).unwrap_or(&Value::Null), ours.get(key).unwrap_or(&Value::Null)));
        }
    }
    // Only the notes or the code tables differ: the bytes mean the same.
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;
    use std::mem::offset_of;

    use crate::slab::SlabHeader;

    #[test]
    fn a_run_s_recordings_come_oldest_first() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["recording-10.mcap", "recording.mcap", "recording-2.mcap", "recording-x.mcap", "other.mcap", "recording-0.mcap"] {
            std::fs::write(dir.path().join(name), b"").unwrap();
        }
        let names: Vec<String> = run_recordings(dir.path()).unwrap().iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(names, ["recording.mcap", "recording-2.mcap", "recording-10.mcap"]);
        assert_eq!(next_recording_path(dir.path()).file_name().unwrap(), "recording-1.mcap");
    }

    fn info() -> RunInfo {
        RunInfo {
            run_id: "0000abcd".into(),
            env: "ant-maze".into(),
            algo: "ns-rl".into(),
            preset: "paper".into(),
            seed: 7,
            generations: 3,
            config_toml: Some("[run]\nseed = 7\n".into()),
        }
    }

    /// A slab whose every byte depends on `i`, so a mix-up shows.
    fn slab(i: u64) -> Box<TrajectorySlab> {
        let mut s: Box<TrajectorySlab> = bytemuck::zeroed_box();
        s.header = SlabHeader {
            run_id: 0xabcd,
            job_id: i,
            policy_id: 100 + i,
            episode_seed: 7 * i,
            sequence: i,
            generation: (i / 4) as u32,
            job_kind: if i % 5 == 4 { JobKind::Improved } else { JobKind::Population } as u32,
            env: env_code(EnvName::AntMaze),
            steps: EPISODE_STEPS as u32,
            sim_id: (i % 2) as u32,
            success: (i == 9) as u32,
            final_bc: [i as f32, -(i as f32)],
            final_torso_z: 0.5,
            goal_distance: 20.0 - i as f32,
            sim_seconds: 0.25,
            reserved: 0,
        };
        for (t, row) in s.obs.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = ((t * 31 + k) as f32 * 0.01 + i as f32).sin();
            }
        }
        for (t, row) in s.act.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = ((t + k) as f32 + i as f32).cos() * 30.0;
            }
        }
        s
    }

    fn population(generation: u32, count: usize) -> Vec<PopulationRow> {
        (0..count)
            .map(|m| {
                let mut row = PopulationRow { policy_id: (generation as u64) << 32 | m as u64, params: [0.0; PARAM_COUNT] };
                for (p, v) in row.params.iter_mut().enumerate() {
                    *v = (p as f32 * 0.001) + m as f32 + generation as f32 * 0.5;
                }
                row
            })
            .collect()
    }

    fn summary_line(g: u32) -> String {
        format!("{{\"generation\":{g},\"episodes\":{},\"k_novelty_before\":null,\"k_novelty_after\":null,\"reached\":false}}", (g + 1) * 8)
    }

    /// A recording of 12 slabs, 3 summaries and 2 populations, chunks of ~3 slabs.
    fn write_sample(compression: Compression) -> Vec<u8> {
        let options = WriterOptions { compression, chunk_bytes: 3 * std::mem::size_of::<TrajectorySlab>() as u64, ..WriterOptions::default() };
        let mut w = RecordingWriter::new(Cursor::new(Vec::new()), &info(), options).unwrap();
        for i in 0..12 {
            w.write_slab(&slab(i), 1_000 + i).unwrap();
            if i % 4 == 3 {
                let g = (i / 4) as u32;
                assert_eq!(w.write_summary(&summary_line(g), 2_000 + i).unwrap(), g);
                if g < 2 {
                    w.write_population(0xabcd, g, &population(g, 3), 3_000 + i).unwrap();
                }
            }
        }
        let stats = w.stats();
        assert_eq!((stats.slabs, stats.summaries, stats.populations), (12, 3, 2));
        w.finish().unwrap().0.into_inner()
    }

    #[test]
    fn slab_layout_matches_the_structs() {
        let fields = slab_fields();
        let find = |name: &str| fields.iter().find(|f| f.name == name).unwrap_or_else(|| panic!("no field {name}"));
        macro_rules! check {
            ($($field:ident: $ty:ty),* $(,)?) => {$(
                let f = find(concat!("header.", stringify!($field)));
                assert_eq!(f.offset, offset_of!(TrajectorySlab, header) + offset_of!(SlabHeader, $field), "{}", f.name);
                assert_eq!(f.size, std::mem::size_of::<$ty>(), "{}", f.name);
            )*};
        }
        check!(
            run_id: u64, job_id: u64, policy_id: u64, episode_seed: u64, sequence: u64, generation: u32, job_kind: u32, env: u32,
            steps: u32, sim_id: u32, success: u32, final_bc: [f32; 2], final_torso_z: f32, goal_distance: f32, sim_seconds: f32,
            reserved: u32,
        );
        assert_eq!(find("obs").offset, offset_of!(TrajectorySlab, obs));
        assert_eq!(find("obs").size, std::mem::size_of::<[[f32; OBS_DIM]; EPISODE_STEPS + 1]>());
        assert_eq!(find("act").offset, offset_of!(TrajectorySlab, act));
        // The fields tile the slab exactly: nothing undescribed, nothing overlapping.
        let mut end = 0;
        for f in &fields {
            assert_eq!(f.offset, end, "{} does not start where the previous field ends", f.name);
            assert_eq!(f.size, 4 * f.shape.iter().product::<usize>() * if f.ty == "u64" { 2 } else { 1 });
            end += f.size;
        }
        assert_eq!(end, std::mem::size_of::<TrajectorySlab>());
        assert_eq!(slab_schema()["size"], std::mem::size_of::<TrajectorySlab>());
    }

    #[test]
    fn population_layout_matches_the_structs() {
        let (header, row) = population_fields();
        assert_eq!(header.iter().map(|f| (f.name.as_str(), f.offset)).collect::<Vec<_>>(), [
            ("run_id", offset_of!(PopulationRecordHeader, run_id)),
            ("generation", offset_of!(PopulationRecordHeader, generation)),
            ("count", offset_of!(PopulationRecordHeader, count)),
        ]);
        assert_eq!(header.iter().map(|f| f.size).sum::<usize>(), std::mem::size_of::<PopulationRecordHeader>());
        assert_eq!(row[0].offset, offset_of!(PopulationRow, policy_id));
        assert_eq!(row[1].offset, offset_of!(PopulationRow, params));
        assert_eq!(row[1].size, PARAM_COUNT * 4);
        assert_eq!(row.iter().map(|f| f.size).sum::<usize>(), std::mem::size_of::<PopulationRow>());
        assert_eq!(population_schema()["rows"]["row_size"], std::mem::size_of::<PopulationRow>());
    }

    #[test]
    fn the_summary_schema_is_the_methods_own() {
        let rl = Channel::Generations.schema(Algo::NsRl);
        assert_eq!(rl["properties"]["k_novelty_before"]["type"], json!(["number", "null"]));
        assert_eq!(rl["properties"]["generation"]["type"], "integer");
        assert!(Channel::Generations.schema(Algo::NsGa)["properties"].get("k_novelty_before").is_none());
    }

    #[test]
    fn written_messages_read_back_identical() {
        for compression in [Compression::Lz4, Compression::Zstd] {
            let bytes = write_sample(compression);
            let rec = Recording::from_bytes(bytes, "sample.mcap").unwrap();
            assert!(rec.is_complete());
            assert_eq!(rec.profile(), PROFILE);
            assert_eq!(rec.run_info().unwrap(), info());
            let slabs: Vec<RecordedSlab> = rec.slabs().collect::<Result<_>>().unwrap();
            assert_eq!(slabs.len(), 12);
            for (i, s) in slabs.iter().enumerate() {
                assert_eq!(s.slab.as_bytes(), slab(i as u64).as_bytes(), "slab {i} ({compression})");
                assert_eq!(s.log_time, 1_000 + i as u64);
            }
            let summaries: Vec<RecordedSummary> = rec.summaries().collect::<Result<_>>().unwrap();
            assert_eq!(summaries.iter().map(|s| s.generation).collect::<Vec<_>>(), [0, 1, 2]);
            assert_eq!(summaries[1].number("episodes"), Some(16.0));
            assert_eq!(summaries[1].number("k_novelty_before"), None);
            assert_eq!(summaries[2].line, summary_line(2));
            let pops: Vec<RecordedPopulation> = rec.populations().collect::<Result<_>>().unwrap();
            assert_eq!(pops.len(), 2);
            assert_eq!(pops[1].generation, 1);
            assert_eq!(pops[1].members, population(1, 3));
            let report = rec.check().unwrap();
            assert!(report.complete && report.lost_bytes == 0, "{report}");
            assert_eq!((report.messages, report.slabs, report.summaries, report.populations), (17, 12, 3, 2));
            // The definitions' chunk, then chunks of 3 slabs (populations add to them).
            assert!(report.chunks >= 5, "{report}");
            // The summary section is one other MCAP readers use: its statistics agree.
            let summary = mcap::Summary::read(&rec.bytes).unwrap().expect("a summary section");
            assert_eq!(summary.stats.unwrap().message_count, 17);
        }
    }

    #[test]
    fn a_killed_writer_leaves_its_finished_chunks_readable() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("killed.mcap");
        let options = WriterOptions { chunk_bytes: 2 * std::mem::size_of::<TrajectorySlab>() as u64, ..WriterOptions::default() };
        // Straight onto the file, as the recorder's bytes are once a chunk ends.
        let file = File::create(&path).unwrap();
        let mut w = RecordingWriter::new(file, &info(), options).unwrap();
        for i in 0..6 {
            w.write_slab(&slab(i), i).unwrap();
        }
        // 6 slabs are in three finished chunks, all on the file; the 7th goes into an
        // open one. Leaving without finish (no Drop either) is what SIGKILL does.
        let finished = std::fs::metadata(&path).unwrap().len();
        w.write_slab(&slab(6), 6).unwrap();
        std::mem::forget(w);
        let rec = Recording::open(&path).unwrap();
        assert!(!rec.is_complete());
        let report = rec.check().unwrap();
        assert_eq!((report.slabs, report.messages, report.chunks), (6, 6, 4), "{report}");
        let len = std::fs::metadata(&path).unwrap().len();
        assert_eq!(report.file_bytes, len);
        assert_eq!(report.recovered_bytes, finished, "{report}");
        assert!(report.lost_bytes > 0, "{report}");
        let text = report.to_string();
        assert!(text.contains("not closed") && text.contains("6 slabs") && text.contains("lost"), "{text}");
        for (i, s) in rec.slabs().enumerate() {
            assert_eq!(s.unwrap().slab.as_bytes(), slab(i as u64).as_bytes());
        }
    }

    /// Where each top-level record of a closed recording's data section ends, by a
    /// walk of its framing (opcode, u64 length, body) from the magic to its DataEnd.
    fn data_record_ends(bytes: &[u8]) -> Vec<usize> {
        let mut ends = Vec::new();
        let mut at = mcap::MAGIC.len();
        while bytes[at] != op::DATA_END {
            at += RECORD_PREFIX + le_u64(bytes, at + 1) as usize;
            ends.push(at);
        }
        ends
    }

    #[test]
    fn a_file_cut_anywhere_reads_up_to_its_last_whole_chunk() {
        let bytes = write_sample(Compression::Lz4);
        let full = Recording::from_bytes(bytes.clone(), "full.mcap").unwrap().check().unwrap();
        let ends = data_record_ends(&bytes);
        let mut last_slabs = 0;
        // Cut at many points, from inside the header to inside the summary.
        for cut in (8..bytes.len()).step_by(bytes.len() / 97) {
            let rec = Recording::from_bytes(bytes[..cut].to_vec(), "cut.mcap").unwrap();
            assert!(!rec.is_complete());
            let report = rec.check().unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
            assert!(report.slabs <= full.slabs, "{report}");
            // Recovered: up to the end of the last record the cut left whole.
            let whole = ends.iter().copied().filter(|&end| end <= cut).max().unwrap_or(mcap::MAGIC.len());
            assert_eq!(report.recovered_bytes, whole as u64, "cut at {cut}: {report}");
            // A longer prefix never recovers less.
            assert!(report.slabs >= last_slabs, "cut at {cut}: {report}");
            last_slabs = report.slabs;
        }
        assert!(last_slabs >= 9, "the last cuts hold nearly everything: {last_slabs}");
    }

    #[test]
    fn not_mcap_files_get_a_clear_error() {
        let err = Recording::from_bytes(b"{\"generation\": 0}\n".to_vec(), "metrics.jsonl").err().unwrap();
        let text = err.to_string();
        assert!(text.contains("metrics.jsonl") && text.contains("not an MCAP file") && text.contains("7b 22"), "{text}");
        let err = Recording::from_bytes(Vec::new(), "empty.mcap").err().unwrap();
        assert!(err.to_string().contains("empty"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        let err = Recording::open(&dir.path().join("absent.mcap")).err().unwrap();
        assert!(err.to_string().contains("absent.mcap"), "{err}");
    }

    #[test]
    fn unknown_schemas_and_encodings_are_named() {
        let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
        let schema = w.add_schema("geometry_msgs/Pose", "ros2msg", b"float64 x").unwrap();
        let ch = w.add_channel(schema, "/pose", "cdr", &BTreeMap::new()).unwrap();
        w.write_to_known_channel(&mcap::records::MessageHeader { channel_id: ch, sequence: 0, log_time: 1, publish_time: 1 }, &[0; 8]).unwrap();
        w.finish().unwrap();
        let err = Recording::from_bytes(w.into_inner().into_inner(), "ros.mcap").err().expect("an error");
        let text = err.to_string();
        assert!(text.contains("ros.mcap") && text.contains("geometry_msgs/Pose") && text.contains("ros2msg") && text.contains("/nsrl/slabs"), "{text}");

        // The right topic with another encoding is just as unknown.
        let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
        let schema = w.add_schema(SLAB_TYPE_NAME, "protobuf", b"").unwrap();
        w.add_channel(schema, SLAB_TOPIC, "protobuf", &BTreeMap::new()).unwrap();
        w.finish().unwrap();
        let text = Recording::from_bytes(w.into_inner().into_inner(), "proto.mcap").err().expect("an error").to_string();
        assert!(text.contains("protobuf") && text.contains(SLAB_TOPIC), "{text}");
    }

    #[test]
    fn another_builds_slab_layout_is_refused() {
        let mut layout = slab_schema();
        layout["fields"][4]["offset"] = json!(36);
        let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
        let schema = w.add_schema(SLAB_TYPE_NAME, POD_ENCODING, &serde_json::to_vec(&layout).unwrap()).unwrap();
        w.add_channel(schema, SLAB_TOPIC, POD_ENCODING, &BTreeMap::new()).unwrap();
        w.finish().unwrap();
        let text = Recording::from_bytes(w.into_inner().into_inner(), "old.mcap").err().expect("an error").to_string();
        assert!(text.contains("layout differs") && text.contains("header.sequence"), "{text}");
    }

    #[test]
    fn bad_messages_are_refused_with_their_topic() {
        let mut w = RecordingWriter::new(Cursor::new(Vec::new()), &info(), WriterOptions::default()).unwrap();
        assert!(w.write_summary("[1, 2]", 0).is_err());
        assert!(w.write_summary("{\"episodes\": 3}", 0).unwrap_err().to_string().contains("generation"));
        // A slab channel message of the wrong size, written around the API.
        let id = w.channel_ids[&Channel::Slabs];
        w.mcap.write_to_known_channel(&mcap::records::MessageHeader { channel_id: id, sequence: 0, log_time: 5, publish_time: 5 }, &[1, 2, 3]).unwrap();
        let rec = Recording::from_bytes(w.finish().unwrap().0.into_inner(), "short.mcap").unwrap();
        let text = rec.slabs().find_map(|e| e.err()).expect("an error").to_string();
        assert!(text.contains(SLAB_TOPIC) && text.contains("3 bytes"), "{text}");
    }

    /// The top-level records of a file: (offset, opcode, length), up to its DataEnd or
    /// to the first one that does not fit.
    fn framing(bytes: &[u8]) -> Vec<(usize, u8, u64)> {
        let mut records = Vec::new();
        let mut at = mcap::MAGIC.len();
        while at + RECORD_PREFIX <= bytes.len() {
            let (opcode, len) = (bytes[at], le_u64(bytes, at + 1));
            if len > (bytes.len() - at - RECORD_PREFIX) as u64 {
                break;
            }
            records.push((at, opcode, len));
            if opcode == op::DATA_END {
                break;
            }
            at += RECORD_PREFIX + len as usize;
        }
        records
    }

    /// Offsets of the file's top-level chunk records.
    fn chunk_offsets(bytes: &[u8]) -> Vec<usize> {
        framing(bytes).into_iter().filter(|r| r.1 == op::CHUNK).map(|r| r.0).collect()
    }

    fn put_u64(bytes: &mut [u8], at: usize, v: u64) {
        bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
    }

    /// `content` as a zstd frame of raw (stored) blocks: compressed the way a crafted
    /// file would be, without a compressor.
    fn zstd_stored(content: &[u8]) -> Vec<u8> {
        const MAX_BLOCK: usize = 128 << 10;
        // Magic; no content size, checksum or dictionary; a 128 KiB window (2^(10+7)).
        let mut frame = vec![0x28, 0xb5, 0x2f, 0xfd, 0x00, 7 << 3];
        let blocks: Vec<&[u8]> = if content.is_empty() { vec![content] } else { content.chunks(MAX_BLOCK).collect() };
        for (i, block) in blocks.iter().enumerate() {
            let last = (i + 1 == blocks.len()) as u32;
            frame.extend_from_slice(&(last | (block.len() as u32) << 3).to_le_bytes()[..3]);
            frame.extend_from_slice(block);
        }
        frame
    }

    /// A chunk record holding `content` (records, as a chunk decompresses to), with no CRC.
    fn chunk_record(compression: &str, content: &[u8]) -> Vec<u8> {
        let data = if compression == "zstd" { zstd_stored(content) } else { content.to_vec() };
        let mut body = Vec::new();
        body.extend_from_slice(&[0; 16]);
        body.extend_from_slice(&(content.len() as u64).to_le_bytes());
        body.extend_from_slice(&0u32.to_le_bytes());
        body.extend_from_slice(&(compression.len() as u32).to_le_bytes());
        body.extend_from_slice(compression.as_bytes());
        body.extend_from_slice(&(data.len() as u64).to_le_bytes());
        body.extend_from_slice(&data);
        let mut record = vec![op::CHUNK];
        record.extend_from_slice(&(body.len() as u64).to_le_bytes());
        record.extend_from_slice(&body);
        record
    }

    /// Reads everything a tool would; Err with the first error. Never panics on any file.
    fn read_all(bytes: Vec<u8>) -> Result<(RecoveryReport, Vec<RecordedSlab>)> {
        let rec = Recording::from_bytes(bytes, "crafted.mcap")?;
        let report = rec.check()?;
        let slabs = rec.slabs().collect::<Result<Vec<_>>>()?;
        Ok((report, slabs))
    }

    /// The slabs, read once as the learner's warm-up does.
    fn read_slabs(bytes: Vec<u8>) -> Result<Vec<RecordedSlab>> {
        Recording::from_bytes(bytes, "crafted.mcap")?.slabs().collect()
    }

    fn damage(bytes: Vec<u8>) -> String {
        match read_all(bytes) {
            Err(e) => e.to_string(),
            Ok((report, _)) => panic!("read a damaged file as if whole: {report}"),
        }
    }

    const HUGE: u64 = 1 << 62;

    #[test]
    fn absurd_lengths_are_refused_before_anything_is_allocated() {
        let whole = write_sample(Compression::Lz4);
        let chunks = chunk_offsets(&whole);
        assert!(chunks.len() >= 5, "{chunks:?}");

        // A top-level record claiming 2^62 bytes in a closed file is damage ...
        let mut bytes = whole.clone();
        put_u64(&mut bytes, chunks[2] + 1, HUGE);
        let text = damage(bytes.clone());
        assert!(text.contains("crafted.mcap") && text.contains(&format!("byte {}", chunks[2])) && text.contains(&HUGE.to_string()), "{text}");
        // ... and in a file that was never closed, where the writer stopped: what is
        // before it reads.
        bytes.truncate(framing(&whole).last().unwrap().0);
        let (report, slabs) = read_all(bytes).unwrap();
        assert!(!report.complete && report.chunks == 2 && slabs.len() == 3, "{report}");

        // A chunk that claims 2^62 bytes decompressed.
        let mut bytes = whole.clone();
        put_u64(&mut bytes, chunks[1] + RECORD_PREFIX + 16, HUGE);
        let text = damage(bytes);
        assert!(text.contains("decompressed") && text.contains(&HUGE.to_string()), "{text}");

        // A record inside a chunk that claims 2^62 bytes (what made mcap's chunk reader
        // allocate them), in a compressed chunk and in a stored one, in place of the
        // first chunk of messages.
        let data_only = &whole[..framing(&whole).last().unwrap().0];
        let mut inner = vec![op::MESSAGE];
        inner.extend_from_slice(&HUGE.to_le_bytes());
        inner.extend_from_slice(&[0; 22]);
        for compression in ["zstd", ""] {
            let crafted = [&data_only[..chunks[1]], &chunk_record(compression, &inner), &data_only[chunks[2]..]].concat();
            let text = damage(crafted);
            assert!(text.contains(&format!("byte {}", chunks[1])) && text.contains(&HUGE.to_string()), "{compression:?}: {text}");
        }
        // The crafted chunks are sound otherwise: with a whole message in them, they read.
        let slab_channel = 1u16;
        let mut message = vec![op::MESSAGE];
        let record_body = [&slab_channel.to_le_bytes()[..], &[0; 20], slab(0).as_bytes()].concat();
        message.extend_from_slice(&(record_body.len() as u64).to_le_bytes());
        message.extend_from_slice(&record_body);
        for compression in ["zstd", ""] {
            let crafted = [&data_only[..chunks[1]], &chunk_record(compression, &message), &data_only[chunks[2]..]].concat();
            let (_, slabs) = read_all(crafted).unwrap_or_else(|e| panic!("{compression:?}: {e}"));
            assert_eq!(slabs[0].slab.as_bytes(), slab(0).as_bytes(), "{compression:?}");
        }

        // A string that claims 4 GiB (mcap's parser reserves what a string claims).
        let (metadata_at, _, _) = *framing(&whole).iter().find(|r| r.1 == op::METADATA).unwrap();
        let mut bytes = whole.clone();
        bytes[metadata_at + RECORD_PREFIX..][..4].copy_from_slice(&u32::MAX.to_le_bytes());
        let text = damage(bytes);
        assert!(text.contains("metadata name") && text.contains("4294967295"), "{text}");

        // A footer whose summary lies outside the file.
        let mut bytes = whole.clone();
        let footer_at = bytes.len() - mcap::MAGIC.len() - RECORD_PREFIX - FOOTER_BODY as usize;
        put_u64(&mut bytes, footer_at + RECORD_PREFIX, HUGE);
        assert!(damage(bytes).contains("footer"));

        // The writer never makes what the reader refuses.
        let too_big = WriterOptions { chunk_bytes: MAX_CHUNK_TARGET_BYTES + 1, ..WriterOptions::default() };
        assert!(RecordingWriter::new(Cursor::new(Vec::new()), &info(), too_big).is_err());
        let mut w = RecordingWriter::new(Cursor::new(Vec::new()), &info(), WriterOptions::default()).unwrap();
        assert!(w.write_population(1, 0, &population(0, MAX_POPULATION_MEMBERS + 1), 0).unwrap_err().to_string().contains("at most"));
        w.write_population(1, 0, &population(0, MAX_POPULATION_MEMBERS), 0).unwrap();
    }

    #[test]
    fn a_chunk_cut_half_way_reads_up_to_the_chunk_before() {
        for compression in [Compression::Lz4, Compression::Zstd] {
            let whole = write_sample(compression);
            let records = framing(&whole);
            let mut slabs_before = 0;
            for &(at, opcode, len) in &records {
                if opcode != op::CHUNK {
                    continue;
                }
                let (report, slabs) = read_all(whole[..at + RECORD_PREFIX + len as usize / 2].to_vec()).unwrap();
                assert!(!report.complete && report.recovered_bytes == at as u64, "{compression}: {report}");
                assert_eq!(slabs.len(), slabs_before, "{compression}: cut in the chunk at byte {at}");
                for (i, s) in slabs.iter().enumerate() {
                    assert_eq!(s.slab.as_bytes(), slab(i as u64).as_bytes());
                }
                slabs_before = read_all(whole[..at + RECORD_PREFIX + len as usize].to_vec()).unwrap().1.len();
            }
            assert_eq!(slabs_before, 12);
        }
    }

    #[test]
    fn flipped_bytes_anywhere_read_what_is_whole_or_give_an_error() {
        use rand::{Rng, SeedableRng};
        /// Random positions per sample, beside every byte of the framing and every
        /// EVERY_NTH byte of the file's first and last records.
        const RANDOM_FLIPS: usize = 200;
        const EVERY_NTH: usize = 7;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(97);
        for compression in [Compression::Lz4, Compression::Zstd] {
            let whole = write_sample(compression);
            let mut positions: Vec<usize> = (0..RANDOM_FLIPS).map(|_| rng.gen_range(0..whole.len())).collect();
            // Every byte of each top-level record's opcode and length, and of each chunk's header.
            for (at, opcode, _) in framing(&whole) {
                let header = if opcode == op::CHUNK { CHUNK_FIXED_BYTES as usize + 4 + compression.as_str().len() + 8 } else { 0 };
                positions.extend(at..at + RECORD_PREFIX + header);
            }
            // Header, metadata, attachment and the definitions' chunk; the summary and footer.
            let definitions_end = chunk_offsets(&whole)[1];
            positions.extend((0..definitions_end).step_by(EVERY_NTH));
            positions.extend((whole.len().saturating_sub(2048)..whole.len()).step_by(EVERY_NTH));
            let (mut errors, mut whole_reads) = (0, 0);
            for &pos in &positions {
                let mut bytes = whole.clone();
                bytes[pos] ^= 0xff;
                let outcome = std::panic::catch_unwind(|| read_slabs(bytes)).unwrap_or_else(|_| panic!("{compression}: flipping byte {pos} panicked"));
                match outcome {
                    Err(e) => {
                        assert!(e.to_string().contains("crafted.mcap"), "{e}");
                        errors += 1;
                    }
                    // What reads is what was written.
                    Ok(slabs) => {
                        for (i, s) in slabs.iter().enumerate() {
                            assert_eq!(s.slab.as_bytes(), slab(i as u64).as_bytes(), "{compression}: flipping byte {pos} changed slab {i}");
                        }
                        whole_reads += (slabs.len() == 12) as usize;
                    }
                }
            }
            // Both happen: flips in indexes and times are harmless, in data they are caught.
            assert!(errors > RANDOM_FLIPS / 2 && whole_reads > 0, "{compression}: {errors} errors, {whole_reads} whole reads of {}", positions.len());
        }
    }

    #[test]
    fn chunks_end_by_age_too() {
        let options = WriterOptions { max_chunk_age: Duration::from_millis(30), ..WriterOptions::default() };
        let mut w = RecordingWriter::new(Cursor::new(Vec::new()), &info(), options).unwrap();
        assert_eq!(w.chunk_due_in(), None);
        w.write_slab(&slab(0), 0).unwrap();
        assert!(!w.flush_if_due().unwrap());
        std::thread::sleep(Duration::from_millis(40));
        assert!(w.flush_if_due().unwrap());
        assert_eq!(w.stats().chunks, 2);
        assert_eq!(w.chunk_due_in(), None);
    }

    #[test]
    fn recordings_never_overwrite_each_other() {
        let dir = tempfile::tempdir().unwrap();
        let first = next_recording_path(dir.path());
        assert_eq!(first.file_name().unwrap(), RECORDING_FILE);
        RecordingWriter::create(&first, &info(), WriterOptions::default()).unwrap().finish().unwrap();
        assert!(RecordingWriter::create(&first, &info(), WriterOptions::default()).is_err());
        assert_eq!(next_recording_path(dir.path()).file_name().unwrap(), "recording-1.mcap");
    }
}
