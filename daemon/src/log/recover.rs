//! `shakerd recover`: every complete record of a possibly cut MCAP file, rewritten into a
//! valid, indexed file.
//!
//! The input is read by [`LogReader`], so memory is bounded by its largest record, not its
//! size, and what a cut or corrupt input lost is said with its byte offset. The output is a
//! new file (an existing one is never overwritten, the input never), synced to the disk
//! before [`recover`] returns; if recovering fails, the incomplete output is removed.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use mcap::records::{Channel, MessageHeader, Record};
use mcap::{Attachment, McapError, WriteOptions, Writer};

use super::{End, Item, LogReader};

/// What [`recover`] found.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecoverReport {
    /// Messages copied.
    pub messages: u64,
    /// Messages copied per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Metadata records copied.
    pub metadata: u64,
    /// Attachments copied.
    pub attachments: u64,
    /// Whether the input ended cleanly (false: cut inside a record or chunk, the partial
    /// tail was dropped).
    pub clean_end: bool,
    /// Why reading stopped, if it was not the end of a valid file: the reason, with the byte
    /// offset where the input stops being readable.
    pub stopped_by: Option<String>,
}

/// Rewrite every complete record of a possibly truncated MCAP file `input` into a valid,
/// indexed, new file `output`: the messages of every complete chunk (and complete top-level
/// message), the metadata and the attachments, up to the footer, the cut, or the first
/// record that is malformed (which [`RecoverReport::stopped_by`] names, with its offset).
///
/// # Errors
/// `output` exists or is `input`; `input` cannot be read or is not an MCAP file; writing or
/// syncing `output` fails (it is then removed).
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport> {
    if let (Ok(a), Ok(b)) = (input.canonicalize(), output.canonicalize()) {
        if a == b {
            anyhow::bail!(
                "refusing to recover {} into itself: name another output",
                input.display()
            );
        }
    }
    let mut reader = LogReader::open(input)?;
    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(output)
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                anyhow::anyhow!(
                    "{} exists: not overwriting it (remove it or name another output)",
                    output.display()
                )
            } else {
                anyhow::Error::new(e).context(format!("creating {}", output.display()))
            }
        })?;
    copy(&mut reader, file, output).inspect_err(|_| {
        // Ours: it was created above.
        let _ = std::fs::remove_file(output);
    })
}

/// Copy what `reader` reads into `file`, then sync it.
fn copy(reader: &mut LogReader<File>, file: File, output: &Path) -> Result<RecoverReport> {
    let writing = || format!("writing {}", output.display());
    let mut writer = WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .create(BufWriter::new(file))
        .with_context(writing)?;
    let mut copier = Copier::default();
    let mut report = RecoverReport::default();
    loop {
        match reader.read_next(|item| copier.item(item, &mut writer, &mut report)) {
            Ok(None) => break,
            Ok(Some(Ok(()))) => {}
            Ok(Some(Err(Fault::Input(reason)))) => {
                report.stopped_by = Some(reader.malformed(reason).to_string());
                break;
            }
            Ok(Some(Err(Fault::Output(e)))) => return Err(e).with_context(writing),
            // A read error (a bad sector, after a power cut) ends the input like a cut: what
            // was recovered up to it is kept.
            Err(e) => {
                report.stopped_by = Some(e.to_string());
                break;
            }
        }
    }
    match reader.end() {
        Some(End::Complete) => report.clean_end = true,
        Some(End::Cut(cut)) => report.stopped_by = Some(cut.reason.clone()),
        None => {}
    }
    writer.finish().with_context(writing)?;
    let file = writer
        .into_inner()
        .into_inner()
        .map_err(|e| e.into_error())
        .with_context(writing)?;
    file.sync_all()
        .with_context(|| format!("syncing {}", output.display()))?;
    sync_dir(output).with_context(|| format!("syncing the directory of {}", output.display()))?;
    Ok(report)
}

/// Make the new file's directory entry durable too.
fn sync_dir(file: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        let dir = match file.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        File::open(dir)?.sync_all()?;
    }
    #[cfg(not(unix))]
    let _ = file;
    Ok(())
}

/// Why copying an item failed.
enum Fault {
    /// The input makes no sense (a message on an undefined channel): stop, keep what was
    /// copied.
    Input(String),
    /// The output could not be written.
    Output(McapError),
}

/// Input ids to output ids. Schemas and channels are written when their first message is.
#[derive(Default)]
struct Copier {
    /// Input schema id → (name, encoding, data).
    schema_defs: BTreeMap<u16, (String, String, Vec<u8>)>,
    /// Input schema id → output schema id.
    schemas: BTreeMap<u16, u16>,
    /// Input channels defined, by id.
    pending: BTreeMap<u16, Channel>,
    /// Input channel id → (output channel id, topic).
    channels: BTreeMap<u16, (u16, String)>,
}

type Out = Writer<BufWriter<File>>;

impl Copier {
    fn item(
        &mut self,
        item: Item<'_>,
        w: &mut Out,
        report: &mut RecoverReport,
    ) -> Result<(), Fault> {
        match item {
            Item::Record { record, .. } => self.record(record, w, report),
            Item::Chunk(chunk) => chunk
                .records
                .into_iter()
                .try_for_each(|r| self.record(r, w, report)),
        }
    }

    fn record(
        &mut self,
        rec: Record<'_>,
        w: &mut Out,
        report: &mut RecoverReport,
    ) -> Result<(), Fault> {
        match rec {
            Record::Schema { header, data } => {
                self.schema_defs
                    .insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(ch) => {
                self.pending.insert(ch.id, ch);
            }
            Record::Message { header, data } => {
                let (id, topic) = self.channel(header.channel_id, w)?;
                w.write_to_known_channel(
                    &MessageHeader {
                        channel_id: id,
                        ..header
                    },
                    &data,
                )
                .map_err(Fault::Output)?;
                report.messages += 1;
                *report.per_topic.entry(topic).or_insert(0) += 1;
            }
            Record::Metadata(m) => {
                w.write_metadata(&m).map_err(Fault::Output)?;
                report.metadata += 1;
            }
            Record::Attachment { header, data, .. } => {
                w.attach(&Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .map_err(Fault::Output)?;
                report.attachments += 1;
            }
            _ => {}
        }
        Ok(())
    }

    /// The output channel (and its topic) for input channel `id`, written with its schema on
    /// first use.
    fn channel(&mut self, id: u16, w: &mut Out) -> Result<(u16, String), Fault> {
        if let Some((out, topic)) = self.channels.get(&id) {
            return Ok((*out, topic.clone()));
        }
        let ch = self.pending.get(&id).ok_or_else(|| {
            Fault::Input(format!(
                "message on channel {id}, which was not defined before it"
            ))
        })?;
        let schema = match ch.schema_id {
            0 => 0,
            sid => match self.schemas.get(&sid) {
                Some(s) => *s,
                None => {
                    let (name, encoding, data) = self.schema_defs.get(&sid).ok_or_else(|| {
                        Fault::Input(format!(
                            "channel {id} ({}) names schema {sid}, which was not defined before it",
                            ch.topic
                        ))
                    })?;
                    let s = w.add_schema(name, encoding, data).map_err(Fault::Output)?;
                    self.schemas.insert(sid, s);
                    s
                }
            },
        };
        let out = w
            .add_channel(schema, &ch.topic, &ch.message_encoding, &ch.metadata)
            .map_err(Fault::Output)?;
        self.channels.insert(id, (out, ch.topic.clone()));
        Ok((out, ch.topic.clone()))
    }
}

#[cfg(test)]
mod tests;
