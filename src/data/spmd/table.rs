//! Streaming reads of SPMD tables: plain CSV, `.csv.gz` or `.csv.zip`; byte-order mark,
//! CRLF, Java-style exponents; columns found by name, case-insensitively. Lines and fields
//! are bounded (`data.max_line_bytes`, `data.max_field_bytes`), so that a crafted file cannot
//! take memory without bound: a longer one stops the read, naming the file and the line.

use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};

/// The three SPMD tables the importer reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TableKind {
    /// Mobileye camera targets.
    FrontTargets,
    /// Host-vehicle data.
    Wsu,
    /// Camera lane model.
    Lane,
}

impl TableKind {
    /// The table's name as SPMD spells it.
    pub fn name(self) -> &'static str {
        match self {
            Self::FrontTargets => "DataFrontTargets",
            Self::Wsu => "DataWsu",
            Self::Lane => "DataLane",
        }
    }
}

/// Why a table cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    /// No file for the table in the directory.
    #[error("no {table} table in {dir} (looked for {table}*.csv, .csv.gz, .csv.zip, case-insensitively)")]
    NotFound {
        /// Table name.
        table: &'static str,
        /// Directory searched.
        dir: PathBuf,
    },
    /// Two candidate files.
    #[error("{dir} holds more than one {table} table: {first} and {second}")]
    Ambiguous {
        /// Table name.
        table: &'static str,
        /// Directory searched.
        dir: PathBuf,
        /// One file.
        first: String,
        /// Another.
        second: String,
    },
    /// Required columns are missing from the header.
    #[error("{path} is not an SPMD {table} table: missing column(s) {missing}")]
    MissingColumns {
        /// The file.
        path: PathBuf,
        /// Table name.
        table: &'static str,
        /// Comma-separated missing column names.
        missing: String,
    },
    /// I/O or decompression failure.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What happened.
        message: String,
    },
}

/// Finds the file of `kind` in `dir`.
pub fn find_table(dir: &Path, kind: TableKind) -> Result<PathBuf, TableError> {
    let io_err = |e: io::Error| TableError::Io { path: dir.to_owned(), message: e.to_string() };
    let wanted = kind.name().to_ascii_lowercase();
    let mut found: Option<PathBuf> = None;
    let mut entries: Vec<PathBuf> =
        std::fs::read_dir(dir).map_err(io_err)?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for path in entries {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
        let table_file = name.contains(&wanted)
            && (name.ends_with(".csv")
                || name.ends_with(".csv.gz")
                || name.ends_with(".csv.zip")
                || name.ends_with(".zip"));
        if !table_file || !path.is_file() {
            continue;
        }
        if let Some(first) = &found {
            return Err(TableError::Ambiguous {
                table: kind.name(),
                dir: dir.to_owned(),
                first: first.display().to_string(),
                second: path.display().to_string(),
            });
        }
        found = Some(path);
    }
    found.ok_or_else(|| TableError::NotFound { table: kind.name(), dir: dir.to_owned() })
}

/// Counts the bytes that pass through, for progress bars.
struct Counting<R> {
    inner: R,
    count: Arc<AtomicU64>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

/// Bounds on what one row of a table may hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RowLimits {
    /// Longest line [bytes] (its line end excluded).
    pub line_bytes: usize,
    /// Longest field [bytes].
    pub field_bytes: usize,
}

/// Passes text through while no line is longer than `max` bytes; a longer one is an error
/// naming its line and the setting that bounds it, before a CSV reader buffers it.
pub struct LineBounded<R> {
    inner: R,
    max: usize,
    /// 1-based number of the line being read.
    line: u64,
    /// Bytes of it so far.
    length: usize,
    /// What bounds it, for the message.
    setting: &'static str,
}

impl<R> LineBounded<R> {
    /// `inner` with lines of at most `max` bytes, the bound named `setting` in errors.
    pub fn new(inner: R, max: usize, setting: &'static str) -> Self {
        Self { inner, max, line: 1, length: 0, setting }
    }
}

impl<R: Read> Read for LineBounded<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        for &b in &buf[..n] {
            if b == b'\n' {
                self.line += 1;
                self.length = 0;
            } else if b != b'\r' {
                self.length += 1;
                if self.length > self.max {
                    return Err(io::Error::new(
                        io::ErrorKind::InvalidData,
                        format!("line {} is longer than {} bytes ({})", self.line, self.max, self.setting),
                    ));
                }
            }
        }
        Ok(n)
    }
}

/// Hashes the bytes that pass through (the decompressed CSV text).
struct Hashing<R> {
    inner: R,
    hasher: Sha256,
}

impl<R: Read> Read for Hashing<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
}

/// An open table: a CSV reader over the (decompressed) text with its columns located.
pub struct Table {
    /// The file.
    pub path: PathBuf,
    /// Table kind.
    pub kind: TableKind,
    /// Size of the file on disk [bytes].
    pub file_bytes: u64,
    /// Bytes of the file read so far (compressed bytes for compressed files).
    pub bytes_read: Arc<AtomicU64>,
    reader: csv::Reader<Hashing<LineBounded<Box<dyn Read + Send>>>>,
    columns: Vec<usize>,
    required: Vec<String>,
    limits: RowLimits,
}

/// Reads `file`, opened from `path`, as a table of `kind` whose `required` columns must all
/// be present; the returned table yields their values in the order of `required`, each row
/// within `limits`. (The caller opens the file: an import job's files are opened so that
/// none is the store's own, `app::user_files`.)
pub fn open_table(
    file: File,
    path: &Path,
    kind: TableKind,
    required: &[&str],
    limits: RowLimits,
) -> Result<Table, TableError> {
    let io_err = |e: &dyn std::fmt::Display| TableError::Io { path: path.to_owned(), message: e.to_string() };
    let file_bytes = file.metadata().map_err(|e| io_err(&e))?.len();
    let bytes_read = Arc::new(AtomicU64::new(0));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let text: Box<dyn Read + Send> = if name.ends_with(".zip") {
        Box::new(open_zip_entry(file, bytes_read.clone()).map_err(|e| io_err(&e))?)
    } else {
        let counted = Counting { inner: BufReader::with_capacity(1 << 20, file), count: bytes_read.clone() };
        if name.ends_with(".gz") { Box::new(flate2::read::MultiGzDecoder::new(counted)) } else { Box::new(counted) }
    };
    // SPMD tables hold no quoted fields: without quoting, every line is one record, so the
    // line bound bounds every record and field.
    let bounded = LineBounded::new(text, limits.line_bytes, "data.max_line_bytes");
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .quoting(false)
        .buffer_capacity(64 << 10)
        .from_reader(Hashing { inner: bounded, hasher: Sha256::new() });
    let header = reader.byte_headers().map_err(|e| io_err(&e))?.clone();
    let names: Vec<String> = header
        .iter()
        .map(|h| String::from_utf8_lossy(h).trim().trim_start_matches('\u{feff}').to_ascii_lowercase())
        .collect();
    let mut columns = Vec::with_capacity(required.len());
    let mut missing = Vec::new();
    for r in required {
        match names.iter().position(|n| n == &r.to_ascii_lowercase()) {
            Some(i) => columns.push(i),
            None => missing.push(*r),
        }
    }
    if !missing.is_empty() {
        return Err(TableError::MissingColumns {
            path: path.to_owned(),
            table: kind.name(),
            missing: missing.join(", "),
        });
    }
    let required = required.iter().map(|r| r.to_string()).collect();
    Ok(Table { path: path.to_owned(), kind, file_bytes, bytes_read, reader, columns, required, limits })
}

/// The first CSV entry of a zip archive as a stream. The `zip` crate's entry reader borrows
/// its archive, so a thread decompresses into a bounded channel of chunks: memory stays
/// bounded whatever the entry's size. Compressed bytes are counted as they are read.
fn open_zip_entry(file: File, count: Arc<AtomicU64>) -> io::Result<ChannelReader> {
    let counted = Counting { inner: BufReader::with_capacity(1 << 20, file), count };
    let mut archive = zip::ZipArchive::new(SeekCounting(counted)).map_err(io::Error::other)?;
    let index = (0..archive.len())
        .find(|&i| archive.name_for_index(i).is_some_and(|n| n.to_ascii_lowercase().ends_with(".csv")))
        .ok_or_else(|| io::Error::other("the zip archive holds no .csv file"))?;
    let (tx, rx) = std::sync::mpsc::sync_channel::<io::Result<Vec<u8>>>(4);
    std::thread::spawn(move || {
        let mut entry = match archive.by_index(index) {
            Ok(e) => e,
            Err(e) => {
                let _ = tx.send(Err(io::Error::other(e)));
                return;
            }
        };
        loop {
            let mut chunk = vec![0u8; 1 << 16];
            match entry.read(&mut chunk) {
                Ok(0) => return,
                Ok(n) => {
                    chunk.truncate(n);
                    if tx.send(Ok(chunk)).is_err() {
                        return; // the reader went away
                    }
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            }
        }
    });
    Ok(ChannelReader { rx, chunk: Vec::new(), pos: 0 })
}

/// A seekable [`Counting`] reader (zip archives need `Seek`).
struct SeekCounting(Counting<BufReader<File>>);

impl Read for SeekCounting {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.0.read(buf)
    }
}

impl io::Seek for SeekCounting {
    fn seek(&mut self, pos: io::SeekFrom) -> io::Result<u64> {
        self.0.inner.seek(pos)
    }
}

/// Reads the chunks a decompressing thread sends.
struct ChannelReader {
    rx: std::sync::mpsc::Receiver<io::Result<Vec<u8>>>,
    chunk: Vec<u8>,
    pos: usize,
}

impl Read for ChannelReader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        while self.pos >= self.chunk.len() {
            match self.rx.recv() {
                Ok(Ok(chunk)) => {
                    self.chunk = chunk;
                    self.pos = 0;
                }
                Ok(Err(e)) => return Err(e),
                Err(_) => return Ok(0), // the thread finished: end of the entry
            }
        }
        let n = buf.len().min(self.chunk.len() - self.pos);
        buf[..n].copy_from_slice(&self.chunk[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

/// One data row's located fields, and where it came from.
pub struct Row<'a> {
    record: &'a csv::ByteRecord,
    columns: &'a [usize],
    names: &'a [String],
    /// 1-based line number in the file.
    pub line: u64,
}

impl Row<'_> {
    /// Field `i` (in the order of the `required` columns) as text.
    pub fn text(&self, i: usize) -> &str {
        std::str::from_utf8(self.record.get(self.columns[i]).unwrap_or(b"")).unwrap_or("").trim()
    }

    /// The text of the required column named `name` (for messages), or `?`.
    pub fn text_of(&self, name: &str) -> &str {
        self.names.iter().position(|n| n.eq_ignore_ascii_case(name)).map_or("?", |i| self.text(i))
    }

    /// Field `i` as a 64-bit integer (accepts `12.0`).
    pub fn int(&self, i: usize) -> Option<i64> {
        let t = self.text(i);
        t.parse::<i64>()
            .ok()
            .or_else(|| t.parse::<f64>().ok().filter(|v| v.fract() == 0.0 && v.abs() < 9e15).map(|v| v as i64))
    }

    /// Field `i` as a finite float (Java-style exponents such as `-9.5000006E-3` included).
    pub fn float(&self, i: usize) -> Option<f64> {
        self.text(i).parse::<f64>().ok().filter(|v| v.is_finite())
    }
}

/// A problem with one row, for the import report.
#[derive(Clone, Debug, PartialEq)]
pub struct Malformed {
    /// The file.
    pub path: PathBuf,
    /// 1-based line number.
    pub line: u64,
    /// What is wrong.
    pub message: String,
}

impl Table {
    /// Calls `f` on every data row; rows the CSV layer rejects (wrong field count, bad
    /// UTF-8) go to `malformed`. Returns the number of data rows read and the sha256 of the
    /// table's text.
    pub fn for_each_row(
        mut self,
        mut f: impl FnMut(&Row<'_>),
        mut malformed: impl FnMut(Malformed),
    ) -> Result<(u64, String), TableError> {
        let mut record = csv::ByteRecord::new();
        let mut rows = 0u64;
        loop {
            match self.reader.read_byte_record(&mut record) {
                Ok(true) => {
                    rows += 1;
                    // One row per line (SPMD has no quoted line breaks) after the header.
                    // The csv crate's own line count is off by one with CRLF line ends.
                    let line = rows + 1;
                    if let Some(long) = record.iter().position(|f| f.len() > self.limits.field_bytes) {
                        return Err(TableError::Io {
                            path: self.path.clone(),
                            message: format!(
                                "line {line}: field {} is longer than {} bytes (data.max_field_bytes)",
                                long + 1,
                                self.limits.field_bytes
                            ),
                        });
                    }
                    if record.len() <= *self.columns.iter().max().unwrap_or(&0) {
                        malformed(Malformed {
                            path: self.path.clone(),
                            line,
                            message: format!("{} fields, fewer than the header's", record.len()),
                        });
                        continue;
                    }
                    f(&Row { record: &record, columns: &self.columns, names: &self.required, line });
                }
                Ok(false) => break,
                Err(e) => {
                    let line = rows + 2;
                    match e.kind() {
                        csv::ErrorKind::UnequalLengths { .. } | csv::ErrorKind::Utf8 { .. } => {
                            rows += 1;
                            malformed(Malformed { path: self.path.clone(), line, message: e.to_string() });
                        }
                        _ => return Err(TableError::Io { path: self.path.clone(), message: e.to_string() }),
                    }
                }
            }
        }
        let hasher = std::mem::take(&mut self.reader.get_mut().hasher);
        Ok((rows, format!("{:x}", hasher.finalize())))
    }
}
